"""Generated rooms (data/sim/generate.py) and the cross-room ablation (eval/ablation/rooms.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from data import ScenarioError
from data.sim import load_scenario
from data.sim.generate import CHANGES, LARGE, MODERATE, RoomSpec, blocked_links, generate_room, write_room
from eval.ablation.rooms import across_rooms, room_rows, without_novelty
from tests.helpers import run_cli


@pytest.mark.parametrize("seed", range(0, 40, 3))
def test_every_generated_map_is_a_valid_scenario_whose_changes_block_links(seed: int) -> None:
    room = generate_room(seed)
    spec = RoomSpec()
    nominal = load_scenario(f"generate:{seed}")  # the scenario checks: the robot fits at every grid point
    assert spec.size[0] <= nominal.size[0] <= spec.size[1] and spec.size[0] <= nominal.size[1] <= spec.size[1]
    assert spec.anchors[0] <= len(nominal.anchors) <= spec.anchors[1]
    assert np.all((nominal.anchors[:, 2] >= spec.anchor_height[0]) & (nominal.anchors[:, 2] <= spec.anchor_height[1]))
    assert not nominal.obstacles and not blocked_links(nominal).any()
    kinds = [kind for kind, _ in room.changes]
    assert len(kinds) == spec.changes and {kinds[0] in LARGE, kinds[1] in MODERATE} == {True}
    for k, kind in enumerate(kinds, start=1):
        changed = load_scenario(f"generate:{seed}:{k}")
        assert changed.obstacles and all(b.name.startswith(kind) for b in changed.obstacles)
        assert changed.furniture == nominal.furniture and np.array_equal(changed.anchors, nominal.anchors)
        assert blocked_links(changed).any()


def test_the_same_seed_gives_the_same_room_and_the_catalogue_is_drawn_from() -> None:
    assert generate_room(7) == generate_room(7)
    assert generate_room(7) != generate_room(8)
    seen = {kind for seed in range(60) for kind, _ in generate_room(seed).changes}
    assert len(seen) >= 0.8 * len(CHANGES)


def test_written_files_are_ordinary_scenarios_equal_to_the_generated_ones(tmp_path: Path) -> None:
    room = generate_room(11)
    paths = write_room(room, tmp_path)
    assert [p.name for p in paths][0] == "room-011.toml" and len(paths) == 1 + len(room.changes)
    for k, path in enumerate(paths):
        from_file, generated = load_scenario(path), load_scenario(f"generate:11:{k}")
        assert from_file.name == generated.name
        assert from_file.boxes == generated.boxes and np.array_equal(from_file.anchors, generated.anchors)
        assert from_file.grid == generated.grid and from_file.size == generated.size


def test_bad_generated_names_are_one_line_errors() -> None:
    for name in ("generate:x", "generate:3:9", "generate:-1", "generate:1:2:3"):
        with pytest.raises(ScenarioError, match="generate:SEED|has changes"):
            load_scenario(name)


def test_rooms_command_writes_files_and_plots(tmp_path: Path, capsys) -> None:
    rc, out, _ = run_cli(capsys, "rooms", "5-6", "--out", tmp_path, "--plot")
    assert rc == 0 and out.count("wrote") == 4
    assert (tmp_path / "room-005.toml").is_file() and (tmp_path / "room-006.png").stat().st_size > 10_000
    rc, _, err = run_cli(capsys, "rooms", "6-5", "--out", tmp_path)
    assert rc == 2 and "ends before it starts" in err


def _row(room: str, scenario: str, policy: str, variant: str, seed: int, ate: float, nees: float = 0.95) -> dict:
    return {"room": room, "scenario": scenario, "policy": policy, "variant": variant, "seed": seed,
            "ate_rmse": ate, "nees_in_band": nees}  # fmt: skip


def test_room_report_pairs_by_map_and_seed_against_the_rooms_best_classical_policy() -> None:
    rows = []
    for seed in (0, 1):
        for room, scale in (("room-a", 1.0), ("room-b", 2.0)):
            changed = f"{room}-1-column"
            rows += [
                _row(room, room, "fixed", "-", seed, 0.10 * scale),
                _row(room, room, "novelty", "rng", seed, 0.11 * scale, nees=0.8),
                _row(room, changed, "gating", "-", seed, 0.20 * scale),
                _row(room, changed, "robust", "-", seed, 0.25 * scale),
                _row(room, changed, "oracle", "-", seed, 0.10 * scale),
                _row(room, changed, "novelty", "rng", seed, (0.16 if room == "room-a" else 0.44) * scale),
                _row(room, changed, "map+gating", "rng", seed, 0.20 * scale),
                _row(room, changed, "map+novelty-mix+gating", "rng", seed, 0.15 * scale),
            ]
    per_room = {r.room: r for r in room_rows(rows) if r.policy == "novelty"}
    assert per_room["room-a"].best_classical == "gating" and per_room["room-a"].pairs == 2
    assert per_room["room-a"].changed_ratio == pytest.approx(0.8)
    assert per_room["room-b"].changed_ratio == pytest.approx(2.2)
    assert per_room["room-a"].oracle_ratio == pytest.approx(1.6)
    assert per_room["room-a"].nominal_ratio == pytest.approx(1.1)
    (a,) = across_rooms(list(per_room.values()))
    assert a.rooms == 2 and a.changed_median == pytest.approx(1.5) and a.worst_room == "room-b"
    assert a.share_at_or_below == 0.5 and a.rooms_above_110 == 1 and a.nominal_nees_median == pytest.approx(0.8)
    # Novelty's own share: the chain against itself without its novelty part (map+gating; novelty
    # alone against nothing, NaN).
    assert np.isnan(a.without_novelty_median)
    mixed = [r for r in room_rows(rows) if r.policy == "map+novelty-mix+gating"]
    assert [r.without_novelty for r in mixed] == pytest.approx([0.75, 0.75])
    assert without_novelty("map+novelty+residual+gating") == "map+residual+gating" and without_novelty("gating") is None


def test_ablate_runs_generated_rooms_with_a_detector_per_room(tmp_path: Path, capsys) -> None:
    cfg = tmp_path / "rooms.toml"
    cfg.write_text(
        'rooms = [3, 4]\nseeds = [0]\npolicies = ["fixed", "gating", "novelty", "map+gating"]\nvariants = ["rng"]\n'
        "duration = 20.0\n"
        "[training]\ntrajectories = 1\nduration = 20.0\nepochs = 2\nseeds = [0, 1]\n"
    )
    rc, _, err = run_cli(capsys, "ablate", cfg, "--out", tmp_path / "out", "--workers", "1")
    assert rc == 0, err
    lines = (tmp_path / "out" / "results.csv").read_text().splitlines()
    rows = [dict(zip(lines[0].split(","), line.split(","), strict=True)) for line in lines[1:]]
    assert {r["room"] for r in rows} == {"room-003", "room-004"}
    maps = {r["scenario"] for r in rows if r["room"] == "room-003"}
    assert maps == {"room-003", *(generate_room(3).name(k) for k in (1, 2))}
    assert {r["variant"] for r in rows if r["policy"] == "novelty"} == {"rng/s0", "rng/s1"}
    assert len(list((tmp_path / "out" / "models").glob("rng-*.pt"))) == 4  # per room, per training seed
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "## Across rooms" in summary and "| room-003 | novelty | rng/s1 | gating |" in summary
    assert (tmp_path / "out" / "rooms.png").is_file()
    # The room's radio map, from one nominal trajectory of 20 s, already takes the place's own errors
    # out of its nominal runs (the tuning rooms: 0.58 x fixed in the median room, 60 s, three trajectories).
    ate = {(r["room"], r["policy"], r["variant"]): float(r["ate_rmse"]) for r in rows if r["scenario"] == r["room"]}
    for room in ("room-003", "room-004"):
        assert ate[room, "map+gating", "rng/s0"] < 0.9 * ate[room, "fixed", "-"], ate
    from eval.rerun_log import entity_counts

    logged = " ".join(entity_counts(tmp_path / "out" / "ablation.rrd"))
    assert "room-003" in logged and "room-004" not in logged  # one room in the scene, not two drawn over each other


def test_a_detector_trained_in_a_worker_is_the_one_trained_here(tmp_path: Path) -> None:
    """Trainings run on the ablation's executor; on one thread each, the bytes do not depend on where."""
    from data.sim import simulate_trajectory
    from eval.ablation.plan import Training, train
    from eval.executors import local

    simulate_trajectory("generate:2", 0, duration=20.0).save(tmp_path / "nominal")
    jobs = [Training("rng", s, 3, 0.65, 0.15, (str(tmp_path / "nominal"),), str(tmp_path / f"w{s}.pt")) for s in (0, 1)]
    assert sorted(local(2)(train, jobs)) == [job.model for job in jobs]
    train(Training("rng", 0, 3, 0.65, 0.15, (str(tmp_path / "nominal"),), str(tmp_path / "here.pt")))
    assert (tmp_path / "here.pt").read_bytes() == (tmp_path / "w0.pt").read_bytes()
    assert (tmp_path / "w1.pt").read_bytes() != (tmp_path / "w0.pt").read_bytes()


def test_a_recording_the_filter_never_starts_on_is_reported_and_the_sweep_goes_on(tmp_path: Path, capsys) -> None:
    """Room 204's metal shelf hides two of its five anchors all the time on this path: no fix is ever
    self-consistent. The run is a row of its own (``started`` 0, no metrics), left out of the tables."""
    cfg = tmp_path / "rooms.toml"
    cfg.write_text('rooms = [204]\nseeds = [1]\npolicies = ["fixed", "gating"]\nduration = 60.0\npath = "random"\n')
    rc, _, err = run_cli(capsys, "ablate", cfg, "--out", tmp_path / "out", "--workers", "1")
    assert rc == 0, err
    lines = (tmp_path / "out" / "results.csv").read_text().splitlines()
    rows = [dict(zip(lines[0].split(","), line.split(","), strict=True)) for line in lines[1:]]
    failed = {r["scenario"] for r in rows if r["started"] == "0"}
    assert failed == {"room-204-1-metal-shelf"}
    assert all(r["ate_rmse"] == "" for r in rows if r["started"] == "0")
    assert all(float(r["ate_rmse"]) < 0.5 for r in rows if r["started"] == "1")
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "never started" in summary and "room-204-1-metal-shelf seed 1" in summary
    assert "| room-204-1-metal-shelf |" not in summary


def test_the_paired_table_holds_every_policy_that_reads_the_detector() -> None:
    """Novelty policies are found by what they read, not by their name's parts: the mixture rule,
    with the map, with a gate, is paired with the best classical policy like ``novelty``."""
    from eval.ablation.report import paired_rows

    rows = [
        _row("", "case-c", p, v, seed, ate)
        for seed in (0, 1, 2)
        for p, v, ate in (
            ("fixed", "-", 0.10), ("gating", "-", 0.02), ("oracle", "-", 0.015), ("map+gating", "rng", 0.019),
            ("novelty-mix+gating", "rng", 0.018), ("map+novelty-mix+gating", "rng", 0.017),
        )
    ]  # fmt: skip
    paired = {r.policy: r for r in paired_rows(rows)}
    assert set(paired) == {"novelty-mix+gating", "map+novelty-mix+gating"}
    assert paired["map+novelty-mix+gating"].best_classical == "gating"
