"""Bad layouts raise LayoutError naming file, row and column; bad options raise ConfigError
with a one-line message naming the option (SPEC §1)."""

from __future__ import annotations

from pathlib import Path

import pytest

from agvmarl.errors import AgvmarlError, ConfigError, LayoutError
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.layout import generate_layout, load_layout, parse_layout

GOOD = "C.so\n..s.\n.E..\n.P##\n"

# name -> (layout text, row, col) of the first problem; None where it has no cell.
BAD = {
    "ragged rows": ("C.so\n..s\n.E..\n.P##\n", 2, 4),
    "unknown character": ("C.so\n..x.\n.E..\n.P##\n", 2, 3),
    "E without P": ("C.so\n..sE\n.E..\n.P##\n", 2, 4),
    "E touching two P": ("C.so\n..s.\n....\nPEP#\n", 4, 2),
    "P without E": ("C.so\n..s.\n.E..\n.P#P\n", 4, 4),
    "unreachable cell": ("C.so\n..s.\n.E.#\n.P#.\n", 4, 4),
    "unreachable storage": ("C.so\n..s#\n.E#s\n.P##\n", 3, 4),
    "storage enclosed by storage": ("C...\n.sss\n.sss\n.sos\n....\n.E..\n.P##\n", 3, 3),
    "entrance only behind storage": ("C..s.\n.E.sE\n.P.sP\n...o.\n", 2, 5),
    "no empty storage": ("C.ss\n..s.\n.E..\n.P##\n", None, None),
    "no shelves": ("C.oo\n..o.\n.E..\n.P##\n", None, None),
    "no charger": ("..so\n..s.\n.E..\n.P##\n", None, None),
    "no picking station": ("C.so\n..s.\n....\n..##\n", None, None),
    "empty file": ("\n\n", None, None),
}


def _write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "bad_layout.txt"
    path.write_text(text)
    return str(path)


def test_good_layout_loads(tmp_path: Path) -> None:
    layout = load_layout(_write(tmp_path, GOOD))
    assert (layout.rows, layout.cols, layout.n_stations, layout.n_chargers) == (4, 4, 1, 1)
    WarehouseBatch(layout).reset(seed=0)


@pytest.mark.parametrize("case", list(BAD))
def test_bad_layout_names_file_row_col(tmp_path: Path, case: str) -> None:
    text, row, col = BAD[case]
    path = _write(tmp_path, text)
    with pytest.raises(LayoutError) as info:
        load_layout(path)
    err = info.value
    message = str(err)
    assert "\n" not in message
    assert err.source == path and message.startswith(path)
    assert (err.row, err.col) == (row, col), message
    if row is not None:
        assert message.startswith(f"{path}:{row}:{col}:"), message
    assert isinstance(err, AgvmarlError)


def test_more_agvs_than_chargers(tmp_path: Path) -> None:
    path = _write(tmp_path, GOOD)
    with pytest.raises(LayoutError, match="charging") as info:
        WarehouseBatch(path, n_agents=2)
    assert str(info.value).startswith(path)


def test_layout_larger_than_state_grid(tmp_path: Path) -> None:
    path = _write(tmp_path, GOOD)
    with pytest.raises(LayoutError, match="state") as info:
        WarehouseBatch(path, state_size=3)
    assert str(info.value).startswith(path)
    big = generate_layout(block_rows=6, block_cols=2)  # 21 rows > 20
    with pytest.raises(LayoutError, match="state"):
        WarehouseBatch(big, state_size=20)
    WarehouseBatch(big, state_size=21)
    # By default the state grid grows to the layout (issue 15; tests/sim/test_any_layout.py).
    assert WarehouseBatch(big).state_shape == (1, 21, 7)


def test_missing_layout_file(tmp_path: Path) -> None:
    with pytest.raises(LayoutError, match="no such layout"):
        load_layout(str(tmp_path / "nope.txt"))


def test_parse_layout_names_the_source() -> None:
    with pytest.raises(LayoutError) as info:
        parse_layout("C.so\n..x.\n.E..\n.P##\n", name="inline")
    assert str(info.value).startswith("inline:2:3:")


@pytest.mark.parametrize(
    "kwargs",
    [
        {"block_rows": 0},
        {"stations": 0},
        {"empty_fraction": 1.0},
        {"chargers": 0},
        {"stations": 9},
        {"block_height": 3, "block_width": 3},
        {"block_rows": True},
        {"block_rows": "3"},
        {"block_rows": 2.5},
        {"empty_fraction": "0.1"},
        {"seed": -1},
        {"block_rows": 10**6, "block_cols": 10**6},  # would be terabytes
        {"chargers": 10**9},
    ],
)
def test_generate_layout_rejects_bad_parameters(kwargs: dict) -> None:
    with pytest.raises(LayoutError, match=next(iter(kwargs)) + "|cells"):
        generate_layout(**kwargs)


def test_layout_text_must_be_text() -> None:
    with pytest.raises(LayoutError, match="layout text must be a str, got bytes"):
        parse_layout(b"C.E\n.oP\n")


def test_generate_layout_puts_many_chargers_on_several_rows() -> None:
    layout = generate_layout(block_rows=2, block_cols=3, chargers=25)  # 10 columns
    assert layout.n_chargers == 25
    charger_rows = {int(c) // layout.cols for c in layout.charger_cells}
    assert charger_rows == {0, 1, 2}


# ---------------------------------------------------------------------- options
BAD_OPTIONS = [
    ("bogus_option", 1),
    ("pick_steps", -1),
    ("max_steps", 0),
    ("max_steps", "ten"),
    ("n_agents", 0),
    ("station_capacity", 0),
    ("view_size", 4),
    ("state_size", 0),
    ("agent_order", "sideways"),
    ("idle", "nap"),
    ("observation", "euclid"),
    ("reward", "euclid"),
    ("state", "pixels"),
]


@pytest.mark.parametrize(("key", "value"), BAD_OPTIONS)
def test_bad_option_raises_config_error_naming_it(key: str, value: object) -> None:
    with pytest.raises(ConfigError) as info:
        WarehouseBatch("small", **{key: value})
    message = str(info.value)
    assert key in message and "\n" not in message


# The same bad values straight into the dataclass (type coercion is from_mapping's job).
RANGE_OPTIONS = [kv for kv in BAD_OPTIONS if kv not in (("bogus_option", 1), ("max_steps", "ten"))]


@pytest.mark.parametrize(("key", "value"), RANGE_OPTIONS)
def test_config_validates_on_construction(key: str, value: object) -> None:
    with pytest.raises(ConfigError, match=key):
        WarehouseConfig(**{key: value})


def test_num_envs_must_be_positive() -> None:
    for bad in (0, True, 2.0):
        with pytest.raises(ConfigError, match="num_envs"):
            WarehouseBatch("small", num_envs=bad)


def test_config_may_be_a_mapping_and_nothing_else() -> None:
    assert WarehouseBatch("small", config={"max_steps": 7}).config.max_steps == 7
    with pytest.raises(ConfigError, match="unknown config key max_step"):
        WarehouseBatch("small", config={"max_step": 7})
    with pytest.raises(ConfigError, match="config must be a WarehouseConfig or a mapping"):
        WarehouseBatch("small", config="max_steps=7")


def test_numpy_integers_and_non_finite_numbers() -> None:
    import numpy as np

    from agvmarl.config import from_mapping
    from agvmarl.learn.config import TrainConfig

    assert WarehouseBatch("small", n_agents=np.int64(2)).n_agents == 2
    for key in ("lr", "w_local", "gamma"):
        for value in (float("inf"), float("nan")):
            with pytest.raises(ConfigError, match=f"{key}: expected a finite number"):
                from_mapping(TrainConfig, {key: value})


def test_choose_refuses_nan_scores_and_epsilon_outside_0_1() -> None:
    import numpy as np

    core = WarehouseBatch("small", num_envs=2)
    core.reset(seed=0)
    scores = np.zeros((2, core.n_agents, 5))
    scores[0, 0, 0] = np.nan  # would win every argmax: silently STOP
    with pytest.raises(ValueError, match="NaN"):
        core.choose(scores)
    for eps in (-0.1, 2.0, float("nan")):
        with pytest.raises(ValueError, match=r"epsilon must be in \[0, 1\]"):
            core.choose(np.zeros_like(scores), epsilon=eps)
    with pytest.raises(ValueError, match="scores must be numbers"):
        core.choose(np.full(scores.shape, "a"))


def test_step_rejects_malformed_actions() -> None:
    core = WarehouseBatch("small", num_envs=2)
    n = core.n_agents
    for bad in ([[0] * n], [[5] * n] * 2, [[-1] * n] * 2, [[0.5] * n] * 2):
        with pytest.raises(ValueError):
            core.step(bad)
    with pytest.raises(ValueError):
        core.step([[0] * n] * 2, order=[[0] * n] * 2)  # not a permutation
    with pytest.raises(ValueError, match="order must be integers"):  # 0.5 … would truncate
        core.step([[0] * n] * 2, order=[[i + 0.5 for i in range(n)]] * 2)
    with pytest.raises(ValueError, match="env 1, agent 2 has 9"):
        core.step([[0] * n, [0, 0, 9] + [0] * (n - 3)])


def test_set_options_may_be_written_bare_or_as_the_learners_spell_them():
    from agvmarl.sim.config import WarehouseConfig, warehouse_config_from_overrides

    bare = warehouse_config_from_overrides(["pick_steps=5", "idle=return"])
    learner = warehouse_config_from_overrides(["env.pick_steps=5", "env.idle=return"])
    assert bare == learner == WarehouseConfig(pick_steps=5, idle="return")
    with pytest.raises(ConfigError, match="unknown config key max_step"):
        warehouse_config_from_overrides(["env.max_step=20"])
    with pytest.raises(ConfigError, match="pick_steps"):
        warehouse_config_from_overrides(["pick_steps=many"])


@pytest.mark.parametrize(
    ("seed", "message"),
    [
        (-1, "got -1"),
        (2**63, "must be in 0 … 2\\*\\*63-1"),  # a uint64 to numpy
        (2**64, "must be integers in 0"),  # past uint64: numpy holds it as an object
        (2**63 - 1, "environment b plays seed \\+ b"),  # environment 1 would get 2**63
        ([0, -3], "got -3"),
        ([0.5, 1.5], "must be integers"),
    ],
)
def test_bad_seeds_are_refused_by_name(seed: object, message: str) -> None:
    env = WarehouseBatch("small", num_envs=2)
    with pytest.raises(ConfigError, match=message):
        env.reset(seed=seed)  # type: ignore[arg-type]
    env.reset(seed=2**63 - 2)  # the largest first seed of two environments is fine


def test_cli_seeds_and_episodes_are_checked(capsys: pytest.CaptureFixture[str]) -> None:
    from agvmarl.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["simulate", "--seed", "-1"])
    assert stop.value.code == 2
    assert "argument --seed: the seed must be in 0 … 2**63-1, got -1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["layout", "generate", "--seed", "x1"])
    assert "argument --seed: not an integer: 'x1'" in capsys.readouterr().err
    assert main(["simulate", "--episodes", "0"]) == 2
    assert "--episodes must be >= 1, got 0" in capsys.readouterr().err


def test_an_unwritable_output_path_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from agvmarl.cli import main

    (tmp_path / "afile").write_text("x")
    code = main(["layout", "generate", "--out", str(tmp_path / "afile" / "lay.txt")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("agvmarl: error:") and "\n" not in err
    assert "afile" in err and "a file is where a folder must go" in err


def test_layout_names_that_are_empty_or_a_folder(tmp_path: Path) -> None:
    with pytest.raises(LayoutError, match="empty name"):
        load_layout("")
    with pytest.raises(LayoutError, match="a folder, not a layout file"):
        load_layout(str(tmp_path))


def test_one_environments_views_take_a_valid_index() -> None:
    core = WarehouseBatch("small", num_envs=2)
    core.reset(seed=0)
    assert core.snapshot(1)["t"] == 0
    for bad in (-1, 2, 1.0):  # -1 used to give the last environment
        with pytest.raises(ValueError, match="env must be"):
            core.agent_info(bad)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="env must be"):
            core.snapshot(bad)  # type: ignore[arg-type]
