"""The manual items of `deckland check`: answers from a pipe or a terminal, with a timeout."""

from __future__ import annotations

import io
import json
import os
import pty
import socket
import subprocess
import sys
from pathlib import Path

from companion.ops.checklist import MANUAL_ITEMS
from companion.ops.cli_check import LineReader, manual_answers

REPO = Path(__file__).resolve().parents[3]
QUESTIONS = [("a", "A?"), ("b", "B?"), ("c", "C?"), ("d", "D?")]


def test_answers_from_a_pipe_several_lines_at_once() -> None:
    r, w = os.pipe()
    try:
        os.write(w, b"y\nno\nYES\n")  # three answers in one write: none may be lost to buffering
        out = io.StringIO()
        got = manual_answers(QUESTIONS, False, LineReader(r), out, timeout_s=0.2)
        assert got == {"a": True, "b": False, "c": True, "d": None}  # d: no answer within the timeout
        assert out.getvalue() == "A? [y/N] B? [y/N] C? [y/N] D? [y/N] \n"
    finally:
        os.close(r)
        os.close(w)


def test_yes_and_non_interactive() -> None:
    assert manual_answers(QUESTIONS, True, None) == dict.fromkeys("abcd", True)
    assert manual_answers(QUESTIONS, False, None) == dict.fromkeys("abcd", None)


def test_end_of_input_is_no_answer() -> None:
    r, w = os.pipe()
    os.write(w, b"y")
    os.close(w)
    try:
        assert LineReader(r).readline(1.0) is None  # an unterminated answer at EOF does not count
    finally:
        os.close(r)


def test_interactive_on_a_terminal(tmp_path: Path) -> None:
    """On a TTY the questions are asked on stderr; the answers decide the manual items."""
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"log:\n  directory: {tmp_path}\n")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    master, slave = pty.openpty()
    try:
        os.write(master, b"y\ny\nn\ny\n")
        res = subprocess.run(
            [sys.executable, "-c", "import sys; from companion.cli import main; sys.exit(main())", "check", "--json",
             "--no-camera", "--timeout", "0.5", "--url", f"udp://{port}@127.0.0.1:9", "--config", str(cfg)],
            stdin=slave, capture_output=True, text=True, timeout=30, cwd=REPO)
    finally:
        os.close(master)
        os.close(slave)
    items = {i["item"]: i for i in map(json.loads, res.stdout.splitlines())}
    assert res.returncode == 1  # no autopilot on port 9, and one "no"
    assert [items[f"manual.{k}"]["reason"] for k, _ in MANUAL_ITEMS] == ["confirmed", "confirmed", "answered no",
                                                                         "confirmed"]
    assert all(q in res.stderr for _, q in MANUAL_ITEMS)
