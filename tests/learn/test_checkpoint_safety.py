"""Checkpoints never unpickle code: last.pt holds tensors and plain data only, crafted and
old-format files are refused with one clear line, and model.pt files of old runs load."""

from __future__ import annotations

import builtins
from pathlib import Path

import numpy as np
import pytest
import torch

from agvmarl.cli import main
from agvmarl.errors import CheckpointError
from agvmarl.learn import checkpoint as ckpt
from agvmarl.learn import load_learned_policy
from agvmarl.learn.config import resolve_config
from agvmarl.learn.envs import env_factory
from agvmarl.learn.trainer import Trainer

from .conftest import TINY
from .toyenv import CueEnv


def trainer(out: Path, resume: bool = False, **over: object) -> Trainer:
    cfg = resolve_config("qmix-local", overrides={**TINY, **over})
    return Trainer(cfg, env_factory(cfg.layout, cfg.env), out, resume=resume, progress=False)


class _WritesAMarker:
    """Unpickling this calls ``exec``, which writes ``marker``: code run by a pickle."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return builtins.exec, (f"open({str(self.marker)!r}, 'w').write('ran')",)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("run") / "r"
    trainer(run).run()
    return run


def _replace(path: Path, obj: object, digest: bool = True) -> None:
    """Write ``obj`` with the full pickler where a checkpoint was, with a matching sidecar
    (whoever can write the file can write its digest too) or none."""
    torch.save(obj, path)
    side = ckpt.digest_path(path)
    if digest:
        side.write_text(f"{ckpt.file_digest(path)}  {path.name}\n")
    else:
        side.unlink(missing_ok=True)


def _copy_run(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".lock"))
    return dst


def test_last_pt_is_tensors_and_plain_data_with_exact_arrays(finished_run: Path) -> None:
    last = finished_run / "checkpoints" / "last.pt"
    raw = torch.load(last, weights_only=True)  # torch's safe unpickler reads it as it is
    assert raw["format_version"] == ckpt.FORMAT_VERSION == 2
    d = ckpt.load(last, formats=ckpt.RESUME_FORMATS)
    env = d["collector"]["env"]
    seeds = env["arrays"]["seeds"]
    assert seeds.dtype == np.uint64 and seeds.shape == (TINY["num_envs"],)
    assert isinstance(d["buffer"]["payload"], np.ndarray) and d["buffer"]["lengths"].size > 0
    assert isinstance(d["sample_rng"]["state"]["state"], int)  # a 128-bit PCG64 state


def test_a_crafted_last_pt_is_refused_without_running_its_code(
    finished_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _copy_run(finished_run, tmp_path / "r")
    marker = tmp_path / "marker"
    last = run / "checkpoints" / "last.pt"
    _replace(last, {"format_version": ckpt.FORMAT_VERSION, "step": 8, "x": _WritesAMarker(marker)})
    with pytest.raises(CheckpointError, match="unreadable as a checkpoint") as info:
        trainer(run, resume=True)
    assert "builtins.exec" in str(info.value) and "not unpickled" in str(info.value)
    assert not marker.exists()
    argv = ["train", "--out", str(run), "--resume", "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "unreadable as a checkpoint" in err and len(err.strip().splitlines()) == 1
    assert not marker.exists()


def test_a_crafted_model_pt_is_refused_without_running_its_code(
    finished_run: Path, tmp_path: Path
) -> None:
    run = _copy_run(finished_run, tmp_path / "r")
    marker = tmp_path / "marker"
    model = run / "checkpoints" / "model.pt"
    d = torch.load(model, weights_only=True)
    _replace(model, {**d, "agent": _WritesAMarker(marker)}, digest=False)
    with pytest.raises(CheckpointError, match="unreadable as a checkpoint"):
        load_learned_policy(run)
    assert not marker.exists()


def test_a_last_pt_of_the_old_pickled_format_is_refused_as_such(
    finished_run: Path, tmp_path: Path
) -> None:
    run = _copy_run(finished_run, tmp_path / "r")
    last = run / "checkpoints" / "last.pt"
    # Format 1 held NumPy arrays (and the simulator as a pickle) directly.
    old = {"format_version": 1, "step": 8, "collector": {"active": np.ones(2, dtype=bool)}}
    _replace(last, old)
    with pytest.raises(CheckpointError, match="old format") as info:
        trainer(run, resume=True)
    assert "version 1" in str(info.value) and "model.pt still loads" in str(info.value)
    _replace(last, {"format_version": 1, "step": 8})  # plain data, but still version 1
    with pytest.raises(CheckpointError, match="old format"):
        trainer(run, resume=True)


def test_a_model_pt_of_format_1_still_loads(finished_run: Path, tmp_path: Path) -> None:
    run = _copy_run(finished_run, tmp_path / "r")
    model = run / "checkpoints" / "model.pt"
    d = torch.load(model, weights_only=True)
    _replace(model, {**d, "format_version": 1})
    old = load_learned_policy(run)
    new = load_learned_policy(finished_run)
    for a, b in zip(old.agents[0].parameters(), new.agents[0].parameters(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize(
    "value",
    [
        np.array([0, 2**64 - 1, 12345678901234567890], dtype=np.uint64),
        np.array([[True, False], [False, True]]),
        np.arange(12, dtype=">i4").reshape(3, 4),  # big-endian stays big-endian
        np.arange(24, dtype=np.float16).reshape(2, 3, 4)[:, ::2],  # not contiguous
        np.zeros((0, 5), dtype=np.int64),
        np.array(3.5),  # 0-d
    ],
)
def test_arrays_round_trip_exactly(value: np.ndarray, tmp_path: Path) -> None:
    path = tmp_path / "x.pt"
    ckpt.save({"a": [value, (value,)], "b": {"c": value}}, path)
    d = ckpt.load(path)
    for got in (d["a"][0], d["a"][1][0], d["b"]["c"]):
        assert got.dtype == value.dtype and got.shape == value.shape
        assert got.tobytes() == np.ascontiguousarray(value).tobytes()
        assert got.flags.writeable
    assert isinstance(d["a"][1], tuple)


def test_numpy_scalars_keep_their_type_and_object_arrays_are_not_stored(tmp_path: Path) -> None:
    path = tmp_path / "x.pt"
    ckpt.save({"f": np.float32(0.1), "u": np.uint64(2**64 - 1)}, path)
    d = ckpt.load(path)
    assert type(d["f"]) is np.float32 and d["f"] == np.float32(0.1)
    assert type(d["u"]) is np.uint64 and int(d["u"]) == 2**64 - 1
    with pytest.raises(ckpt.CheckpointWriteError):
        ckpt.save({"o": np.array([object()])}, tmp_path / "o.pt")
    assert not (tmp_path / "o.pt").exists()


def test_a_pettingzoo_run_resumes_by_restarting_its_episodes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    spec = env_factory(lambda: CueEnv(n_agents=2, length=10))
    cfg = resolve_config("qmix-local", overrides={**TINY, "env": {}, "layout": spec.name})
    run = tmp_path / "cue"
    assert Trainer(cfg, spec, run, progress=False).run(stop_at=4)["state"] == "interrupted"
    capsys.readouterr()
    resumed = Trainer(cfg, spec, run, resume=True, progress=False)
    assert "episodes in progress restart" in capsys.readouterr().err
    assert resumed.step == 4 and resumed.run()["state"] == "finished"
    status = json.loads((run / "status.json").read_text())
    assert status["exact_resume"] is False and status["training_step"] == TINY["total_steps"]
