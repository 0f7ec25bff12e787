"""Tests of cospec.traces: construction, validation, selection, concat, save/load."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from cospec.traces import TraceSet, load_paper_traces

PAPER = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "paper_initial_traces"


def _set(n: int = 6, T: int = 5, seed: int = 0) -> TraceSet:
    rng = np.random.default_rng(seed)
    labels = np.array([1, 0, -1, 1, 0, 1][:n], dtype=np.int8)
    prov = [{"source": "initial", "iteration": i % 2, "note": f"t{i}"} for i in range(n)]
    return TraceSet(["x", "y"], rng.normal(size=(n, T, 2)), labels=labels, provenance=prov)


def test_basic_fields_and_counts() -> None:
    ts = _set()
    assert ts.signals == ("x", "y")
    assert ts.traces.dtype == np.float64 and ts.traces.shape == (6, 5, 2)
    assert ts.lengths.dtype == np.int64 and (ts.lengths == 5).all()
    assert ts.labels.dtype == np.int8
    assert (len(ts), ts.n_safe, ts.n_unsafe, ts.n_labelled) == (6, 3, 2, 5)
    assert ts.safe_fraction == pytest.approx(3 / 5)
    assert len(ts.safe) == 3 and (ts.safe.labels == 1).all()
    assert len(ts.unsafe) == 2 and len(ts.labelled) == 5
    assert ts.provenance[0] == {"source": "initial", "iteration": 0, "labeler": None, "note": "t0"}
    np.testing.assert_array_equal(ts.signal("y"), ts.traces[:, :, 1])
    with pytest.raises(KeyError, match="no signal 'z'"):
        ts.signal("z")


def test_unlabelled_default_and_nan_fraction() -> None:
    ts = TraceSet(["v"], np.zeros((3, 4, 1)))
    assert (ts.labels == -1).all() and np.isnan(ts.safe_fraction)
    assert ts.provenance[0]["source"] == "unknown"


def test_input_is_copied() -> None:
    arr = np.zeros((2, 3, 1))
    ts = TraceSet(["v"], arr)
    arr[:] = 5.0
    assert (ts.traces == 0).all()


def test_ragged_list_pads_with_last_sample() -> None:
    a = np.arange(6.0).reshape(3, 2)
    b = np.arange(10.0).reshape(5, 2)
    ts = TraceSet(["x", "y"], [a, b])
    assert ts.traces.shape == (2, 5, 2)
    np.testing.assert_array_equal(ts.lengths, [3, 5])
    np.testing.assert_array_equal(ts.traces[0, 3:], [[4.0, 5.0], [4.0, 5.0]])


def test_lengths_rewrite_padding() -> None:
    arr = np.arange(8.0).reshape(1, 8, 1)
    ts = TraceSet(["v"], arr, lengths=[3])
    np.testing.assert_array_equal(ts.traces[0, :, 0], [0, 1, 2, 2, 2, 2, 2, 2])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"signals": "xy"}, "sequence of names"),
        ({"signals": ["x", "x"]}, "duplicate"),
        ({"signals": []}, "at least one"),
        ({"traces": np.zeros((2, 3))}, "expected \\(n, T, 2\\)"),
        ({"traces": np.zeros((2, 3, 3))}, "3 signals"),
        ({"labels": [1, 0]}, "expected \\(3,\\)"),
        ({"labels": [1, 2, 0]}, "trace 1 has 2"),
        ({"labels": [0.5, 1, 0]}, "bool or ints"),
        ({"lengths": [4, 1, 1]}, "lengths\\[0\\] = 4"),
        ({"lengths": [0, 1, 1]}, "lengths\\[0\\] = 0"),
        ({"provenance": [{}, {}]}, "2 entries; expected 3"),
        ({"provenance": [{}, 3, {}]}, "provenance\\[1\\]"),
    ],
)
def test_bad_input_is_named(kwargs: dict, match: str) -> None:
    args = {"signals": ["x", "y"], "traces": np.zeros((3, 3, 2))} | kwargs
    with pytest.raises(ValueError, match=match):
        TraceSet(**args)


def test_nan_is_rejected_with_index() -> None:
    arr = np.zeros((3, 4, 1))
    arr[2, 1, 0] = np.nan
    with pytest.raises(ValueError, match="trace 2 contains NaN"):
        TraceSet(["v"], arr)


def test_select_and_with_labels() -> None:
    ts = _set()
    sub = ts.select([4, 0])
    np.testing.assert_array_equal(sub.traces, ts.traces[[4, 0]])
    assert sub.provenance[0]["note"] == "t4"
    sub.provenance[0]["note"] = "changed"
    assert ts.provenance[4]["note"] == "t4"  # provenance is copied
    assert len(ts.select(np.zeros(6, bool))) == 0
    with pytest.raises(IndexError):
        ts.select([6])
    relab = ts.with_labels(np.array([True, False, True, True, True, False]), labeler="alice")
    np.testing.assert_array_equal(relab.labels, [1, 0, 1, 1, 1, 0])
    assert all(p["labeler"] == "alice" for p in relab.provenance)
    assert ts.labels[2] == -1 and ts.provenance[0]["labeler"] is None  # original untouched


def test_concat_pads_and_checks_signals() -> None:
    a = _set(n=2, T=3)
    b = _set(n=3, T=6, seed=1)
    c = TraceSet.concat([a, b])
    assert c.traces.shape == (5, 6, 2)
    np.testing.assert_array_equal(c.lengths, [3, 3, 6, 6, 6])
    np.testing.assert_array_equal(c.traces[0, 3:], np.repeat(a.traces[0, -1:], 3, axis=0))
    assert c.provenance[2]["note"] == "t0" and len(c.provenance) == 5
    assert a.append(b) == c
    with pytest.raises(ValueError, match="different signals"):
        TraceSet.concat([a, TraceSet(["y", "x"], np.zeros((1, 3, 2)))])
    with pytest.raises(ValueError, match="at least one"):
        TraceSet.concat([])


def test_save_load_round_trip(tmp_path: Path) -> None:
    ts = TraceSet.concat([_set(n=2, T=3), _set(n=3, T=6, seed=1)])
    ts.provenance[0]["score"] = np.float32(0.5)
    out = ts.save(tmp_path / "sub" / "set")
    assert out == tmp_path / "sub" / "set.npz"
    back = TraceSet.load(out)
    ts.provenance[0]["score"] = 0.5
    assert back == ts
    side = json.loads((tmp_path / "sub" / "set.json").read_text())
    assert side["n_traces"] == 5 and side["n_safe"] == ts.n_safe and side["signals"] == ["x", "y"]
    assert TraceSet.load(tmp_path / "sub" / "set") == ts  # suffix optional
    assert not [p for p in (tmp_path / "sub").iterdir() if p.name.endswith(".tmp")]


def test_crash_mid_write_keeps_previous_file(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "set.npz"
    old = _set()
    old.save(path)
    new = _set(seed=7)

    def exploding_savez(f, **arrays):
        f.write(b"PK\x03\x04 partial garbage")
        raise OSError("disk died")

    monkeypatch.setattr(np, "savez_compressed", exploding_savez)
    with pytest.raises(OSError, match="disk died"):
        new.save(path)
    monkeypatch.undo()
    assert TraceSet.load(path) == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set.json", "set.npz"]


def test_load_errors_are_clear(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nothing.npz: no such file"):
        TraceSet.load(tmp_path / "nothing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable .npz"):
        TraceSet.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "partial.npz", traces=np.zeros((1, 2, 1)))
    with pytest.raises(ValueError, match="missing arrays"):
        TraceSet.load(tmp_path / "partial.npz")
    np.savez(tmp_path / "paper.npz", safe=np.zeros((1, 2, 1)), unsafe=np.zeros((1, 2, 1)))
    with pytest.raises(ValueError, match="load_paper_traces"):
        TraceSet.load(tmp_path / "paper.npz")
    good = _set()
    good.save(tmp_path / "good.npz")
    with np.load(tmp_path / "good.npz") as z:
        data = dict(z)
    data["signals"] = np.array(["x", "y", "z"])
    np.savez(tmp_path / "bad.npz", **data)
    with pytest.raises(ValueError, match="does not match 3 signal names"):
        TraceSet.load(tmp_path / "bad.npz")


def test_paper_loader_is_unlabelled_and_keeps_split(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    f = tmp_path / "p.npz"
    np.savez(f, safe=rng.normal(size=(3, 7, 2)), unsafe=rng.normal(size=(2, 7, 2)),
             signals=np.array(["x", "v_x"]))  # fmt: skip
    ts = load_paper_traces(f)
    assert len(ts) == 5 and ts.signals == ("x", "v_x") and (ts.labels == -1).all()
    assert [p["paper_split"] for p in ts.provenance] == ["safe"] * 3 + ["unsafe"] * 2
    assert ts.provenance[3]["paper_index"] == 0 and ts.provenance[0]["source"] == "paper"


@pytest.mark.skipif(not (PAPER / "circle.npz").exists(), reason="paper traces not available")
def test_real_paper_file_loads() -> None:
    ts = load_paper_traces(PAPER / "circle.npz")
    assert ts.traces.shape == (400, 500, 2) and ts.signals == ("x", "y")
    assert os.path.basename(ts.provenance[0]["file"]) == "circle.npz"
