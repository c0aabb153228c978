#!/usr/bin/env python3
"""The example VCU, but every frame it sends has a wrong CRC (byte 0 inverted)."""

from __future__ import annotations

import sys

from _foreign import fv, main


class WrongCrcSender(fv.Sender):
    def encode(self, name, values):
        msg = super().encode(name, values)
        msg.data[0] ^= 0xFF
        return msg


def make(bus, db, stop, args):
    vcu = fv.ForeignVcu(bus, db, stop=stop)
    vcu.tx = WrongCrcSender(db, fv.OUTPUT_MESSAGES)
    return vcu


if __name__ == "__main__":
    sys.exit(main(make, lambda p: None))
