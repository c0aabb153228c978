"""docs/can-contract.md: its generated tables are up to date with the DBC, every DBC message and
signal is in it, and its E2E test vectors are what the project's codec sends."""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

from hypothesis import given
from hypothesis import strategies as st

from hil.can.codec import Encoder, crc8_j1850, e2e_crc, load_dbc

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "gen_can_contract.py"
DOC = ROOT / "docs" / "can-contract.md"


def _load(path: Path, name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


gen = _load(SCRIPT, "gen_can_contract")
foreign = _load(ROOT / "examples" / "foreign_vcu.py", "foreign_vcu")


def _block(text: str, name: str) -> str:
    m = re.search(rf"<!-- BEGIN GENERATED: {re.escape(name)} .*?-->(.*?)<!-- END GENERATED: {re.escape(name)} -->", text, re.S)  # fmt: skip
    assert m, f"block {name} missing"
    return m.group(1)


def _hex(cell: str) -> bytes:
    return bytes.fromhex(cell.strip().strip("`"))


def test_doc_is_up_to_date() -> None:
    r = subprocess.run([sys.executable, str(SCRIPT), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_check_fails_on_a_stale_doc_and_rewrite_fixes_it(tmp_path) -> None:
    doc = tmp_path / "can-contract.md"
    shutil.copy(DOC, doc)
    doc.write_text(doc.read_text().replace("| 0x180 | VCU_TorqueCmd |", "| 0x180 | VCU_Torque |"))
    check = [sys.executable, str(SCRIPT), "--doc", str(doc), "--check"]
    r = subprocess.run(check, capture_output=True, text=True)
    assert r.returncode == 1 and "stale" in r.stderr
    assert subprocess.run(check[:-1], capture_output=True).returncode == 0
    assert doc.read_text() == DOC.read_text()
    assert subprocess.run(check, capture_output=True).returncode == 0
    doc.write_text("no markers here\n")
    r = subprocess.run(check, capture_output=True, text=True)
    assert r.returncode == 2 and "marker pair for block 'messages' not found" in r.stderr


def test_every_dbc_message_and_signal_is_in_the_doc() -> None:
    db = load_dbc()
    text = DOC.read_text()
    messages, signals = _block(text, "messages"), _block(text, "signals")
    rows = [r for r in messages.splitlines() if re.match(r"\| 0x[0-9A-F]{3} \|", r)]
    assert len(rows) == len(db.messages) == 14
    for m in db.messages:
        sender = ", ".join(m.senders)
        assert f"| 0x{m.frame_id:03X} | {m.name} | {sender} |" in messages
        assert f"#### 0x{m.frame_id:03X} {m.name} (" in signals
        section = signals.split(f"#### 0x{m.frame_id:03X} {m.name} (")[1].split("####")[0]
        for s in m.signals:
            row = next(r for r in section.splitlines() if r.startswith(f"| `{s.name}` |"))
            cells = [c.strip() for c in row.strip("|").split("|")]
            assert cells[1:3] == [str(s.start), str(s.length)], s.name
            assert float(cells[4]) == s.scale and float(cells[7]) == s.maximum, s.name
    assert "| 0x180 | VCU_TorqueCmd | VCU | DYNO, MCU1, MCU2 | 8 | 100 |" in messages


def test_doc_test_vectors_equal_the_projects_crc_and_encoder() -> None:
    db = load_dbc()
    enc = Encoder(db)
    block = _block(DOC.read_text(), "test-vectors")
    assert f"`123456789` = `0x{crc8_j1850(b'123456789'):02X}`" in block
    assert crc8_j1850(b"123456789") == 0x4B
    rows = [r for r in block.splitlines() if re.match(r"\| [A-Z0-9]+_\w+ \| 0x", r)]
    assert len(rows) == len(gen.VECTORS) == 10
    for row in rows:
        name, fid, counter, values, did, payload, crc, frame = (
            c.strip() for c in row.strip().strip("|").split("|")
        )
        fid_i = int(fid, 16)
        frame_b = _hex(frame)
        assert db.get_message_by_name(name).frame_id == fid_i
        assert _hex(did) == fid_i.to_bytes(2, "little")
        assert _hex(payload) == frame_b[1:]
        assert int(crc.strip("`"), 16) == frame_b[0] == e2e_crc(fid_i, frame_b)
        vals = {k: float(v) for k, v in (kv.split("=") for kv in values.split(", "))}
        sent = enc.encode(name, vals, counter=int(counter))
        assert bytes(sent.data) == frame_b, name  # the project's encoder sends this very frame
        assert frame_b[1] & 0x0F == int(counter)


@given(st.integers(0, 0x7FF), st.binary(min_size=8, max_size=8))
def test_three_crc_implementations_agree(frame_id: int, data: bytes) -> None:
    ours = e2e_crc(frame_id, data)
    assert gen.e2e_crc(frame_id, data) == ours
    assert foreign.e2e_crc(frame_id, data) == ours
    assert gen.crc8_j1850(data) == crc8_j1850(data) == foreign.crc8_j1850(data)
