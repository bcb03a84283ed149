import json
import re
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from agvmarl.errors import AgvmarlError
from agvmarl.experiments import heatmap, replay, sources
from agvmarl.experiments.synthetic import write_synthetic_run


def test_heatmap_of_runs_side_by_side(tmp_path):
    run = tmp_path / "run"
    write_synthetic_run(run, "iql", "small", 0, total_steps=100, eval_every=50)
    chosen = [sources.resolve(str(run)), sources.from_random("small", seed=1)]
    assert "synthetic" in chosen[0].label
    out, maps = heatmap.heatmaps(chosen, tmp_path / "hm.png", episodes=2, seed=0, steps=40)
    with Image.open(out) as im:
        assert im.size[0] > 1.5 * im.size[1]  # two panels side by side
    agvs = chosen[0].layout.n_chargers  # AGVs default to the number of C cells (8)
    for m in maps:
        assert m.visits.shape == (12, 16)
        # Every AGV's cell counts once per step, reset included: 2 episodes × 41 × 8.
        assert m.visits.sum() == 2 * 41 * agvs
        walls = m.layout.codes == 1
        assert (m.visits[walls] == 0).all()
    svg = heatmap.draw(maps, tmp_path / "hm.svg", scale="log")
    assert "<svg" in svg.read_text()


def test_heatmap_refuses_mixed_layouts(tmp_path):
    with pytest.raises(AgvmarlError, match="different layouts"):
        heatmap.heatmaps(
            [sources.from_random("small"), sources.from_random("large")],
            tmp_path / "x.png",
            episodes=1,
            steps=5,
        )


def test_sources_errors(tmp_path):
    with pytest.raises(AgvmarlError, match="no such run directory"):
        sources.resolve(str(tmp_path / "missing"))
    (tmp_path / "config.yaml").write_text("algo: qmix\nlayout: small\nseed: 0\n")
    # No learners yet, or no checkpoint: either way one AgvmarlError, never a traceback.
    with pytest.raises(AgvmarlError):
        sources.resolve(str(tmp_path))


def test_replay_gif_and_html(tmp_path):
    rec = replay.record(sources.from_random("small", seed=0), seed=2, steps=20)
    assert len(rec.frames) == 21 and rec.frames[-1]["t"] == 20
    gif = replay.write_gif(rec, tmp_path / "r.gif", fps=20, every=3)
    with Image.open(gif) as im:
        assert im.n_frames == 8  # steps 0, 3, …, 18 and the last one
        assert im.size == (16 * 24, 12 * 24 + 40)
    page = replay.write_html(rec, tmp_path / "r.html").read_text()
    assert "http://" not in page and "https://" not in page  # nothing fetched
    data = json.loads(re.search(r'id="replay-data">(.*?)</script>', page, re.S).group(1))
    assert len(data["frames"]) == 21 and len(data["grid"]) == 12
    first = data["frames"][0]
    assert len(first["a"]) == 8 and first["m"]["avg_path_length"] is None  # NaN -> null
    agent = rec.frames[5]["agents"][0]
    assert data["frames"][5]["a"][0][:2] == agent["pos"]


def test_cli_watch_and_heatmap(tmp_path):
    cli = [sys.executable, "-m", "agvmarl.cli"]
    proc = subprocess.run(
        cli
        + [
            "watch",
            "--random",
            "--layout",
            "small",
            "--steps",
            "10",
            "--gif",
            str(tmp_path / "w.gif"),
            "--html",
            str(tmp_path / "w.html"),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "w.gif").stat().st_size > 0 and (tmp_path / "w.html").is_file()
    proc = subprocess.run(
        cli + ["watch", "--random", "--steps", "10"], capture_output=True, text=True
    )
    assert proc.returncode == 2 and "--gif FILE and/or --html FILE" in proc.stderr
    proc = subprocess.run(
        cli
        + [
            "heatmap",
            "--random",
            "--episodes",
            "1",
            "--steps",
            "10",
            "--out",
            str(tmp_path / "h.png"),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert np.asarray(Image.open(tmp_path / "h.png")).size > 0


def test_heat_maps_replays_and_transfer_default_to_episodes_no_run_trained_on():
    from agvmarl.cli import build_parser
    from agvmarl.rundir import HELD_OUT_SEED, eval_seeds, train_seeds

    parser = build_parser()
    assert parser.parse_args(["heatmap", "r"]).seed == HELD_OUT_SEED
    assert parser.parse_args(["watch", "r", "--gif", "g.gif"]).seed == HELD_OUT_SEED
    assert parser.parse_args(["transfer", "r", "--layouts", "small"]).seed is None  # the same
    # A run of seed 0 … 98 that trains on a million episodes and evaluates a million more
    # still never reaches the held-out ones.
    for run_seed in (0, 4, 98):
        last = max(train_seeds(run_seed, 10**6 - 1, 1) + eval_seeds(run_seed, 10**6 - 1, 1))
        assert last < HELD_OUT_SEED
