"""Every command that reads a file reports a bad one the same way: ``cospec: error: PATH: PROBLEM``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cospec.cli import main
from cospec.labeling import LabelContext
from cospec.labeling.protocol import open_batch
from cospec.traces import TraceSet


def error_line(capsys, argv: list[str]) -> str:
    """Run the command; it must fail with exactly one line on stderr, which is returned."""
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("cospec: error: "), err
    return err.rstrip("\n")


@pytest.fixture()
def corrupt(tmp_path):
    path = tmp_path / "corrupt.npz"
    path.write_bytes(b"these bytes are not an npz archive")
    return path


def test_a_corrupt_npz_reads_the_same_in_every_command(tmp_path, capsys, corrupt):
    expected = (
        f"cospec: error: {corrupt}: not a readable .npz archive "
        "(neither a zip archive nor a NumPy array)"
    )
    stl = ["stl", "eval", "G(x < 1)", "--signals", "x", "--traces", corrupt]
    assert error_line(capsys, stl) == expected
    assert error_line(capsys, ["fit", "--case", "circle", "--traces", corrupt]) == expected
    paper = ["fit", "--case", "circle", "--paper", "--oracle", "--traces", corrupt]
    assert error_line(capsys, paper) == expected
    run = ["run", "circle", "--initial-traces", corrupt, "--out", tmp_path / "r", "--quiet"]
    assert error_line(capsys, run) == expected


def test_a_missing_or_wrong_kind_of_file(tmp_path, capsys):
    missing = tmp_path / "missing.npz"
    for argv in (
        ["stl", "eval", "G(x < 1)", "--signals", "x", "--traces", missing],
        ["fit", "--case", "circle", "--traces", missing],
    ):
        assert error_line(capsys, argv) == f"cospec: error: {missing}: no such file"
    folder = tmp_path / "folder.npz"
    folder.mkdir()
    line = error_line(capsys, ["fit", "--case", "circle", "--traces", folder])
    assert line == f"cospec: error: {folder}: is a directory, not a file"
    one = tmp_path / "one.npz"
    with open(one, "wb") as f:
        np.save(f, np.zeros(3))
    line = error_line(capsys, ["stl", "eval", "G(x < 1)", "--signals", "x", "--traces", one])
    assert line == f"cospec: error: {one}: a single NumPy array (.npy), not an .npz archive"
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    line = error_line(capsys, ["stl", "eval", "G(x < 1)", "--signals", "x", "--traces", other])
    assert line.startswith(f"cospec: error: {other}: holds the arrays ['x']; expected 'traces'")
    line = error_line(capsys, ["fit", "--case", "circle", "--traces", other])
    assert line.startswith(f"cospec: error: {other}: not a cospec trace set: missing arrays")


def test_a_case_file_that_is_not_yaml(tmp_path, capsys):
    bad = tmp_path / "mine.yaml"
    bad.write_text("env_id: [unclosed\n")
    expected = f"cospec: error: {bad}: not valid YAML (line 2, column 1: "
    for argv in (
        ["run", bad, "--out", tmp_path / "r", "--quiet"],
        ["baseline", bad, "--kind", "true-stl", "--quiet"],
        ["train", bad, "--algo", "td3", "--out", tmp_path / "t"],
    ):
        assert error_line(capsys, argv).startswith(expected), argv


def test_damaged_json_in_a_run_directory(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "settings.json").write_text('{"case": "circle",')
    line = error_line(capsys, ["run", "--resume", run])
    assert line.startswith(f"cospec: error: {run / 'settings.json'}: not valid JSON (line 1, ")
    (run / "summary.json").write_text("[1, 2]")
    line = error_line(capsys, ["report", run])
    assert line == f"cospec: error: {run / 'summary.json'}: holds a JSON list, not an object"
    (run / "summary.json").write_bytes(b"\xff\xfe{}")
    line = error_line(capsys, ["report", run])
    assert line == f"cospec: error: {run / 'summary.json'}: not UTF-8 text, so not JSON"


def test_resume_refuses_an_option_the_run_would_ignore(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "settings.json").write_text('{"case": "circle"}')
    for flag, argv in (("--n-queries", ["--n-queries", "9"]), ("--set", ["--set", "tau=0.1"]),
                       ("--no-warm-start", ["--no-warm-start"])):  # fmt: skip
        line = error_line(capsys, ["run", "--resume", run, *argv])
        assert line.startswith(f"cospec: error: {flag} does not apply with --resume"), line
        assert "--max-iterations" in line
    line = error_line(capsys, ["run", "--resume", run, "--max-iterations", "0"])
    assert "max_iterations must be a positive integer" in line
    line = error_line(capsys, ["run", "circle", "--paper-rules", "--final-policy", "last_safe"])
    assert line == "cospec: error: --paper-rules contradicts --final-policy", line


def test_a_damaged_checkpoint(tmp_path, capsys):
    out = tmp_path / "t"
    out.mkdir()
    (out / "checkpoint.pt").write_bytes(b"\x80\x04 not a checkpoint")
    argv = ["train", "halfcheetah_velocity", "--algo", "td3", "--out", out, "--resume"]
    line = error_line(capsys, argv)
    assert line.startswith(f"cospec: error: {out / 'checkpoint.pt'}: not a readable cospec ")


def test_a_damaged_batch_for_label_serve(tmp_path, capsys):
    ts = TraceSet(["x", "y"], np.zeros((2, 5, 2)))
    batch = open_batch(ts, LabelContext(tmp_path, 1, "circle", {"kind": "xy"}, labeller="me"))
    meta = batch.label_dir / "meta.json"
    meta.write_text(json.dumps({"n": 2})[:-1])
    line = error_line(capsys, ["label", "serve", tmp_path, "--port", "0"])
    assert line.startswith(f"cospec: error: {meta}: not valid JSON (line 1, ")
    meta.write_text(json.dumps({"n": 2}))
    line = error_line(capsys, ["label", "serve", tmp_path, "--port", "0"])
    assert line == f"cospec: error: {meta}: lacks the field 'iteration'"


def test_the_page_names_a_damaged_batch(tmp_path):
    import httpx

    from cospec.labeling.web import LabelServer

    ts = TraceSet(["x", "y"], np.zeros((2, 5, 2)))
    batch = open_batch(ts, LabelContext(tmp_path, 1, "circle", {"kind": "xy"}, labeller="me"))
    meta = batch.label_dir / "meta.json"
    meta.write_text("{")
    with LabelServer(tmp_path, port=0) as srv:
        r = httpx.get(f"http://127.0.0.1:{srv.port}/api/iter/1/state")
    assert r.status_code == 500
    assert r.json()["error"].startswith(f"{meta}: not valid JSON (line 1, ")
