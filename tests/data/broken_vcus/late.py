#!/usr/bin/env python3
"""The example VCU, but from step --from on every --every-th answer comes --late-s late."""

from __future__ import annotations

import sys
import time

from _foreign import fv, main


class LateVcu(fv.ForeignVcu):
    def __init__(self, *a, late_from: int, every: int, late_s: float, **kw) -> None:
        super().__init__(*a, **kw)
        self.late_from, self.every, self.late_s = late_from, every, late_s
        self.late_answers = 0

    def _send(self, values) -> None:
        k = int(values["torque_cmd_step"])
        if k >= self.late_from and (k - self.late_from) % self.every == 0:
            self.late_answers += 1
            time.sleep(self.late_s)
        super()._send(values)


def flags(p) -> None:
    p.add_argument("--from", dest="late_from", type=int, default=50)
    p.add_argument("--every", type=int, default=25)
    p.add_argument("--late-s", type=float, default=0.6)


def make(bus, db, stop, args) -> LateVcu:
    return LateVcu(bus, db, stop=stop, late_from=args.late_from, every=args.every,
                   late_s=args.late_s)  # fmt: skip


if __name__ == "__main__":
    sys.exit(main(make, flags))
