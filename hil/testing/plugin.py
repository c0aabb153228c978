"""pytest plugin (entry point ``pytest11``: ``hil``) for a team's own test files: run the
project's scenarios against their VCU and assert on the verdict.

    def test_my_vcu(hil):
        r = hil.run_scenario("scenarios/paper_even_noregen.toml", vcu="python my_vcu.py --bus {bus}")
        assert r.passed, r.report           # names the failed criterion, its value, the folder

    def test_my_vcu_in_process(hil_bus, hil_plant):
        plant = hil_plant("scenarios/paper_even_noregen.toml")   # the plant, started on hil_bus
        my_vcu = MyVcu(hil_bus.open())                            # the VCU as the test likes
        ...
        r = plant.result()
        assert r.passed, r.report

Fixtures: ``hil`` (run scenarios: :meth:`Hil.run_scenario`), ``hil_run`` (the same function),
``hil_bus`` (a fresh channel: ``.spec``, ``.env()``, ``.open()``) and ``hil_plant`` (a
scenario's plant on ``hil_bus``, for a VCU the test starts itself). Options: ``--hil-bus``
(``udp_multicast`` by default for VCU commands, ``virtual`` for builtin VCUs,
``socketcan:vcan0``, ...), ``--hil-out DIR`` (keep the recordings there instead of pytest's
tmp_path), ``--hil-startup-timeout S``.

This module is imported by every pytest run in an environment that has the project installed,
so it imports nothing but pytest until a fixture is used.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from hil.testing.buses import CaseBus
    from hil.testing.runner import CaseResult
    from hil.testing.scenario import Scenario

__all__ = ["Hil", "PlantHandle"]


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("hil", "dual-ev-hil scenarios (fixtures hil, hil_run, hil_bus, hil_plant)")
    g.addoption("--hil-bus", default=None, metavar="SPEC",
                help="bus of the hil fixtures: udp_multicast or virtual (a fresh channel per "
                "case), socketcan:vcan0, ...; default: virtual for builtin VCUs, else vcan0 "
                "if there, else udp_multicast")  # fmt: skip
    g.addoption("--hil-out", default=None, metavar="DIR",
                help="keep each case's recording under DIR/<test> (default: pytest's tmp_path)")  # fmt: skip
    g.addoption("--hil-startup-timeout", type=float, default=None, metavar="S",
                help="a VCU must show up on the bus this long after its start (default: the "
                "scenario's, 60 s)")  # fmt: skip


def _test_dir(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    root = request.config.getoption("--hil-out")
    if not root:
        return tmp_path / "hil"
    return Path(root) / re.sub(r"[^A-Za-z0-9_.-]+", "_", request.node.nodeid).strip("_")


class Hil:
    """Runs scenarios for one test; each case's recording goes to its own folder."""

    def __init__(self, out: Path, bus: str | None, startup_timeout_s: float | None) -> None:
        self.out = out
        self.bus = bus
        self.startup_timeout_s = startup_timeout_s
        self.results: list[CaseResult] = []

    def load(self, scenario: str | Path) -> Scenario:
        """The checked scenario (HilError for a bad file, before anything runs)."""
        from hil.testing.scenario import load_scenario

        return load_scenario(scenario)

    def run_scenario(self, scenario: str | Path | Scenario, vcu: str | None = None, *,
                     bus: str | None = None,
                     segment_s: tuple[float, float] | None = None) -> CaseResult:  # fmt: skip
        """Run ``scenario`` against ``vcu`` (a command with {bus}, or builtin[:<strategy>];
        default: the scenario's own vcu); the verdict, with ``.passed`` and ``.report``."""
        from hil.errors import HilError
        from hil.testing.buses import bus_plan
        from hil.testing.runner import case_folders, parse_vcu, run_case
        from hil.testing.scenario import Scenario

        sc = scenario if isinstance(scenario, Scenario) else self.load(scenario)
        sc = sc.with_segment(segment_s)
        text = vcu or sc.vcu
        if text is None:
            raise HilError(f"scenario {sc.path}: no VCU: pass vcu=... to run_scenario")
        spec = parse_vcu(text)
        plan = bus_plan(bus or self.bus, needs_processes=not spec.builtin)
        taken = {r.out.name for r in self.results}
        folder = case_folders([sc], self.out)[0]
        i = 1
        while folder.name in taken:
            i += 1
            folder = self.out / f"{sc.name}-{i}"
        r = run_case(sc, spec, plan.bus_for_case(), folder,
                     startup_timeout_s=self.startup_timeout_s)  # fmt: skip
        self.results.append(r)
        return r


class PlantHandle:
    """A scenario's plant running on a bus in a background thread, for a VCU started by the
    test itself; :meth:`result` waits for the verdict."""

    def __init__(self, run: Callable[[], CaseResult]) -> None:
        self._result: CaseResult | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._body, args=(run,), name="hil-plant",
                                        daemon=True)  # fmt: skip
        self._thread.start()

    def _body(self, run: Callable[[], CaseResult]) -> None:
        try:
            self._result = run()
        except BaseException as exc:  # handed to the test in result()
            self._error = exc

    def result(self, timeout_s: float | None = None) -> CaseResult:
        """Wait for the run to end; the verdict (TimeoutError if it has not ended in time)."""
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise TimeoutError(f"the plant is still running after {timeout_s} s")
        if self._error is not None:
            raise self._error
        assert self._result is not None
        return self._result


@pytest.fixture
def hil(request: pytest.FixtureRequest, tmp_path: Path) -> Hil:
    """Runs scenarios against a VCU: ``hil.run_scenario(path, vcu="python my_vcu.py --bus {bus}")``."""
    return Hil(_test_dir(request, tmp_path), request.config.getoption("--hil-bus"),
               request.config.getoption("--hil-startup-timeout"))  # fmt: skip


@pytest.fixture
def hil_run(hil: Hil) -> Callable[..., CaseResult]:
    """``hil_run(scenario, vcu=...)``: :meth:`Hil.run_scenario` of this test's ``hil``."""
    return hil.run_scenario


@pytest.fixture
def hil_bus(request: pytest.FixtureRequest) -> CaseBus:
    """A fresh bus channel for this test (``--hil-bus`` kind; default udp_multicast, which
    crosses processes): ``.spec`` is its interface:channel, ``.env()`` what a VCU process
    needs (HIL_BUS, CAN_CONFIG with the port), ``.open()`` a python-can bus on it."""
    from hil.testing.buses import bus_plan

    text = request.config.getoption("--hil-bus") or "udp_multicast"
    return bus_plan(text, needs_processes=False).bus_for_case()


@pytest.fixture
def hil_plant(request: pytest.FixtureRequest, tmp_path: Path,
              hil_bus: CaseBus) -> Iterator[Callable[..., PlantHandle]]:  # fmt: skip
    """``hil_plant(scenario)``: the scenario's plant started on ``hil_bus`` in the background;
    the test starts its VCU on the same bus and calls ``.result()`` for the verdict."""
    from hil.testing.runner import VcuSpec, case_folders, run_case
    from hil.testing.scenario import Scenario, load_scenario

    handles: list[PlantHandle] = []
    stop = threading.Event()
    out = _test_dir(request, tmp_path)
    timeout = request.config.getoption("--hil-startup-timeout")

    def start(scenario: str | Path | Scenario,
              segment_s: tuple[float, float] | None = None) -> PlantHandle:  # fmt: skip
        if handles:
            raise RuntimeError("hil_plant: one plant per test (hil_bus is one channel)")
        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        sc = sc.with_segment(segment_s)
        folder = case_folders([sc], out)[0]
        spec = VcuSpec("external", False, external=True)
        h = PlantHandle(lambda: run_case(sc, spec, hil_bus, folder, stop_all=stop,
                                         startup_timeout_s=timeout))  # fmt: skip
        handles.append(h)
        return h

    yield start
    stop.set()  # a test that failed before result(): the plant stops, never hangs here
    for h in handles:
        h._thread.join(timeout=30)
