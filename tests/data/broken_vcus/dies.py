#!/usr/bin/env python3
"""The example VCU, but it crashes (exit 1, a traceback on stderr) at step --at."""

from __future__ import annotations

import sys

from _foreign import fv, main


class DyingVcu(fv.ForeignVcu):
    def __init__(self, *a, die_at: int, **kw) -> None:
        super().__init__(*a, **kw)
        self.die_at = die_at

    def _compute(self, stamp, now_s):
        if stamp >= self.die_at:
            raise RuntimeError(f"dying_vcu: simulated crash at step {stamp}")
        return super()._compute(stamp, now_s)


def make(bus, db, stop, args) -> DyingVcu:
    return DyingVcu(bus, db, stop=stop, die_at=args.at)


if __name__ == "__main__":
    sys.exit(main(make, lambda p: p.add_argument("--at", type=int, default=100)))
