"""Simulated recordings: fingerprint campaigns and robot trajectories in a scenario.

Everything random flows from one seed through :class:`numpy.random.SeedSequence`, so the same seed
gives byte-identical recordings. One campaign recording is one dataset (one "day"): the seed picks
that day's antenna-delay drift, noise level, whether a person stands in the room, and the noise.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from data.errors import ScenarioError
from data.recording import ANCHORS, GRID, GROUND_TRUTH, ODOMETRY, RANGES, TAGS, Recording, Table, make_table, tag_arms
from data.sim.channel import WAVELENGTH, BoxSet, diffuse_taps, specular_paths
from data.sim.geometry import Box, segment_box_lengths
from data.sim.load import load_scenario
from data.sim.materials import MATERIALS
from data.sim.receiver import CIR_PRE, CIR_WINDOW, FULL_LENGTH, FULL_OFFSET, LEAD, WINDOW, Receiver
from data.sim.scenario import Radio, Scenario

SIMULATOR_VERSION = 2
NOMINAL_RANGE_STD = 0.05  # [m]
PATHS = ("lawnmower", "loop", "random", "static", "flight")
# Paths of a tag without wheels under it: a tag on a stand and a drone. Their recordings have no
# odometry and do not say the tag's height (its ground truth has it).
UNWHEELED = ("static", "flight")
FLIGHT_HEIGHTS = (0.5, 2.5)  # [m] the flight's waypoints' heights (held 0.3 m under the ceiling)


@dataclass(frozen=True)
class Day:
    """The day-to-day state of one dataset."""

    seed: int
    antenna_delay: np.ndarray  # (n_anchors,) [m]
    snr_offset_db: float
    person: Box | None


def _stable_seed(*parts: object) -> int:
    return zlib.crc32(repr(parts).encode())


def make_day(scenario: Scenario, seed: int) -> Day:
    var = scenario.variation
    rng = np.random.default_rng(np.random.SeedSequence([seed, 101]))
    delay = rng.normal(0.0, var.antenna_delay_std, len(scenario.anchors))
    snr = float(rng.normal(0.0, var.snr_std_db))
    person = None
    if rng.random() < var.person_probability:
        person = _place_person(scenario, rng)
    return Day(seed, delay, snr, person)


def _place_person(scenario: Scenario, rng: np.random.Generator) -> Box | None:
    """A person somewhere in the room that blocks no anchor's view of the grid area."""
    g = scenario.grid
    xs = g.origin[0] + g.spacing * np.arange(0, g.shape[0] - 0.99, 0.5)
    ys = g.origin[1] + g.spacing * np.arange(0, g.shape[1] - 0.99, 0.5)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, scenario.robot.tag_height)])
    a = np.repeat(scenario.anchors, len(pts), axis=0)
    b = np.tile(pts, (len(scenario.anchors), 1))
    size = np.array(scenario.size)
    for _ in range(200):
        c = rng.uniform([0.4, 0.4], size[:2] - 0.4)
        lo = np.array([c[0] - 0.2, c[1] - 0.15, 0.0])
        hi = np.array([c[0] + 0.2, c[1] + 0.15, 1.75])
        if segment_box_lengths(a, b, lo[None], hi[None]).max() > 0:
            continue
        if any(np.all(lo <= np.array(f.hi)) and np.all(hi >= np.array(f.lo)) for f in scenario.boxes):
            continue
        return Box("person", tuple(lo), tuple(hi), MATERIALS["human"])
    return None


class Simulator:
    """Measurements in one scenario on one day."""

    def __init__(self, scenario: Scenario, day: Day):
        self.scenario = scenario
        self.day = day
        boxes = scenario.boxes + ((day.person,) if day.person else ())
        self.boxes = BoxSet(boxes)
        self.faces = scenario.room_faces() + [f for b in boxes for f in b.faces()]
        self.receiver = Receiver(scenario.radio)
        # The static diffuse structure belongs to the room, not to the novelties: the same in every case.
        self.place_seed = _stable_seed(scenario.size, scenario.anchors.round(3).tolist())

    def measure(
        self, anchor_index: np.ndarray, tags: np.ndarray, rng: np.random.Generator, full_cir: bool = False
    ) -> dict[str, np.ndarray]:
        """One TWR measurement per row: anchor ``anchor_index[i]`` ranging to the tag at ``tags[i]``.

        Returns the range columns of the recording format plus ``cir`` (M, 152 or 1016), ``found``
        (False where no first path crossed the threshold: the exchange failed) and
        ``first_path_peak`` (the detector's first-path amplitude in noise standard deviations).
        """
        sc, radio = self.scenario, self.scenario.radio
        anchors = sc.anchors[anchor_index]
        paths = specular_paths(anchors, tags, self.boxes, self.faces, sc.robot.shield_db)
        taps = diffuse_taps(
            sc.anchor_ids[anchor_index],
            tags,
            paths.distance,
            paths.obstructed,
            WINDOW - LEAD,
            radio,
            self.place_seed,
            _stable_seed("day", self.day.seed),
            sc.variation.diffuse_day_weight,
            rng,
        )
        sigma = np.full(len(tags), self.receiver.noise_amplitude(self.day.snr_offset_db))
        h, start = self.receiver.synthesise(paths.length, paths.gain, paths.distance, taps, sigma, rng)
        toa, peak, found = self.receiver.detect(h)
        mps = self.receiver.metres_per_sample
        rng_noise = rng.normal(0.0, radio.range_noise_std, len(tags))
        rng_m = (start + toa) * mps + self.day.antenna_delay[anchor_index] + rng_noise
        # Powers as a DW1000 reports them: total and first-path (three samples) levels, in dBm.
        level = 20 * np.log10(sigma / (WAVELENGTH / (4 * np.pi))) + radio.power_ref_dbm  # |h|^2 = 1 in dBm
        fp = np.clip(np.round(toa).astype(int), 1, WINDOW - 2)
        rows = np.arange(len(h))
        fp3 = sum(np.abs(h[rows, fp + k]) ** 2 for k in (-1, 0, 1))
        fp_power = 10 * np.log10(fp3) + level
        rx_power = 10 * np.log10(np.maximum(np.sum(np.abs(h) ** 2, axis=1) - WINDOW, 1.0)) + level
        mag = np.abs(h).astype(np.float32)
        if full_cir:
            cir = np.abs(
                (rng.standard_normal((len(h), FULL_LENGTH)) + 1j * rng.standard_normal((len(h), FULL_LENGTH)))
                / np.sqrt(2)
            ).astype(np.float32)
            cir[:, FULL_OFFSET : FULL_OFFSET + WINDOW] = mag
            fp_index = FULL_OFFSET + toa
        else:
            lo = np.clip(np.floor(toa).astype(int) - CIR_PRE, 0, WINDOW - CIR_WINDOW)
            cir = mag[rows[:, None], lo[:, None] + np.arange(CIR_WINDOW)]
            fp_index = toa - lo
        dp_position = paths.length[:, 0] / mps - start
        return {
            "range": rng_m,
            "rx_power": rx_power,
            "fp_power": fp_power,
            "fp_index": fp_index,
            "true_range": paths.distance,
            "bias": rng_m - paths.distance,
            "los": (~paths.obstructed).astype(np.int64),
            "dp_detected": ((~paths.direct_blocked) & (np.abs(toa - dp_position) < 1.0)).astype(np.int64),
            "cir": cir,
            "found": found,
            "first_path_peak": peak,
        }


# -- recordings ------------------------------------------------------------------------------------


def _scenario_meta(scenario: Scenario, seed: int, kind: str, **extra) -> dict:
    return {
        "source": "epsnode-simulator",
        "simulator_version": SIMULATOR_VERSION,
        "scenario": scenario.name,
        "scenario_sha256": scenario.digest,
        "seed": int(seed),
        "kind": kind,
        "frame": "room frame: origin at a floor corner, x/y along the walls, z up",
        "units": {"t": "s", "position": "m", "range": "m", "power": "dBm", "cir": "magnitude / noise std"},
        "tag_height": scenario.robot.tag_height,
        # What a filter should assume for a nominal range: timestamp jitter plus the few centimetres
        # of multipath that every place in a furnished room has.
        "range_variance": NOMINAL_RANGE_STD**2,
        **extra,
    }


def _anchor_table(scenario: Scenario):
    a = scenario.anchors
    return make_table(ANCHORS, anchor_id=scenario.anchor_ids, x=a[:, 0], y=a[:, 1], z=a[:, 2])


def _range_table(t: np.ndarray, aidx: np.ndarray, scenario: Scenario, m: dict, extra: dict | None = None):
    keep = m["found"]
    cols = {
        k: m[k][keep] for k in ("range", "rx_power", "fp_power", "fp_index", "true_range", "bias", "los", "dp_detected")
    }
    n = int(keep.sum())
    cols.update(t=t[keep], anchor_id=scenario.anchor_ids[aidx[keep]], cir_row=np.arange(n))
    for k, v in (extra or {}).items():
        cols[k] = v[keep]
    return make_table(RANGES, **cols), m["cir"][keep], int((~keep).sum())


def _with_outliers(ranges: Table, radio: Radio, rng: np.random.Generator) -> Table:
    """``ranges`` with ``radio.outlier_rate`` of them thrown ``outlier_min``-``outlier_max`` m short or
    long (long where short would leave less than 5 cm), their ``bias`` (the true error) with them."""
    n = len(ranges)
    hit = rng.random(n) < radio.outlier_rate
    size = rng.uniform(radio.outlier_min, radio.outlier_max, n)
    short = rng.random(n) < 0.5
    short &= ranges.range - size > 0.05
    jump = np.where(hit, np.where(short, -size, size), 0.0)
    return ranges.with_columns(range=ranges.range + jump, bias=ranges.bias + jump)


def simulate_campaign(
    scenario: Scenario | str, seed: int, samples: int = 20, rate_hz: float = 40.0, full_cir: bool = False
) -> Recording:
    """A fingerprint campaign: the robot stands at each grid point and takes ``samples`` ranges per anchor."""
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    ss = np.random.SeedSequence(seed)
    rng = np.random.default_rng(ss.spawn(1)[0])
    sim = Simulator(sc, make_day(sc, seed))
    pts = sc.tag_points()
    n_a = len(sc.anchors)
    per_point = samples * n_a
    point = np.repeat(np.arange(len(pts)), per_point)
    aidx = np.tile(np.arange(n_a), samples * len(pts))
    dwell = per_point / rate_hz
    t = point * (dwell + 2.0) + np.tile(np.arange(per_point) / rate_hz, len(pts))
    m = sim.measure(aidx, pts[point], rng, full_cir)
    ranges, cir, lost = _range_table(t, aidx, sc, m, {"point_id": point})
    g = sc.grid.points()
    rec = Recording(
        anchors=_anchor_table(sc),
        ranges=ranges,
        grid=make_table(GRID, point_id=np.arange(len(g)), x=g[:, 0], y=g[:, 1]),
        cir=cir,
        meta=_scenario_meta(
            sc,
            seed,
            "campaign",
            samples_per_anchor=samples,
            lost_measurements=lost,
            person_in_room=sim.day.person is not None,
            cir_length=int(cir.shape[1]),
        ),
    )
    return rec


# -- trajectories ----------------------------------------------------------------------------------


def waypoints(scenario: Scenario, path: str, rng: np.random.Generator) -> np.ndarray:
    g = scenario.grid
    x0, y0 = g.origin
    x1, y1 = x0 + g.spacing * (g.shape[0] - 1), y0 + g.spacing * (g.shape[1] - 1)
    if path == "lawnmower":
        ys = y0 + g.spacing * np.arange(g.shape[1])
        pts = []
        for i, y in enumerate(ys):
            row = [(x0, y), (x1, y)]
            pts += row if i % 2 == 0 else row[::-1]
        pts = np.array(pts)
        return np.vstack([pts, pts[::-1][1:]])
    if path == "loop":
        return np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)])
    if path == "random":
        return rng.uniform([x0, y0], [x1, y1], size=(40, 2))
    if path == "static":  # the grid's middle, where the tag stands the whole time
        return np.array([[(x0 + x1) / 2, (y0 + y1) / 2, scenario.robot.tag_height]])
    if path == "flight":
        lo, hi = FLIGHT_HEIGHTS[0], min(FLIGHT_HEIGHTS[1], scenario.size[2] - 0.3)
        return rng.uniform([x0, y0, lo], [x1, y1, hi], size=(40, 3))
    raise ValueError(f"unknown path {path!r} (known: {', '.join(PATHS)})")


def drive(wps: np.ndarray, speed: float, duration: float, dt: float = 0.01) -> dict[str, np.ndarray]:
    """A differential-drive robot following waypoints (heading controller): true pose and (v, omega)."""
    n = int(round(duration / dt)) + 1
    x = np.empty(n)
    y = np.empty(n)
    th = np.empty(n)
    v = np.zeros(n)
    w = np.zeros(n)
    d0 = wps[1] - wps[0]
    x[0], y[0], th[0] = wps[0, 0], wps[0, 1], np.arctan2(d0[1], d0[0])
    target = 1
    for k in range(n - 1):
        tx, ty = wps[target]
        if np.hypot(tx - x[k], ty - y[k]) < 0.08:
            target = (target + 1) % len(wps)
            tx, ty = wps[target]
        err = np.arctan2(
            np.sin(np.arctan2(ty - y[k], tx - x[k]) - th[k]), np.cos(np.arctan2(ty - y[k], tx - x[k]) - th[k])
        )
        w[k] = np.clip(3.0 * err, -1.5, 1.5)
        v[k] = speed * max(0.0, np.cos(err)) ** 4
        th[k + 1] = th[k] + w[k] * dt
        x[k + 1] = x[k] + v[k] * np.cos(th[k] + 0.5 * w[k] * dt) * dt
        y[k + 1] = y[k] + v[k] * np.sin(th[k] + 0.5 * w[k] * dt) * dt
    return {"t": np.arange(n) * dt, "x": x, "y": y, "theta": th, "v": v, "omega": w}


def fly(wps: np.ndarray, speed: float, duration: float, dt: float = 0.01) -> dict[str, np.ndarray]:
    """A tag without wheels through 3-D waypoints (a drone; one waypoint: a tag on a stand): its
    velocity turns towards the next waypoint at ``speed`` with a 0.5 s lag, so the path bends
    smoothly. The same keys as :func:`drive`, and z; the heading is the direction of travel."""
    n = int(round(duration / dt)) + 1
    p = np.empty((n, 3))
    p[0] = wps[0]
    v = np.zeros(3)
    vs = np.zeros((n, 3))
    target = 1 % len(wps)
    for k in range(n - 1):
        if len(wps) > 1 and np.linalg.norm(wps[target] - p[k]) < 0.15:
            target = (target + 1) % len(wps)
        want = wps[target] - p[k]
        dist = np.linalg.norm(want)
        desired = want / dist * min(speed, dist) if dist > 1e-9 else np.zeros(3)
        v = v + (desired - v) * (dt / 0.5)
        vs[k] = v
        p[k + 1] = p[k] + v * dt
    theta = np.unwrap(np.arctan2(vs[:, 1], vs[:, 0]))
    speed_xy = np.hypot(vs[:, 0], vs[:, 1])
    return {
        "t": np.arange(n) * dt, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "theta": theta,
        "v": speed_xy, "omega": np.r_[np.diff(theta) / dt, 0.0],
    }  # fmt: skip


def simulate_trajectory(
    scenario: Scenario | str,
    seed: int,
    path: str = "lawnmower",
    duration: float = 180.0,
    twr_rate_hz: float = 40.0,
    odom_hz: float = 50.0,
    mocap_hz: float = 100.0,
    full_cir: bool = False,
    tags: Table | np.ndarray | None = None,
    measure_block: int | None = None,
) -> Recording:
    """A robot drives ``path``; ranges round-robin at ``twr_rate_hz``, odometry, motion capture.

    ``measure_block``: simulate the ranges this many at a time, each block with its own random
    stream (other numbers than in one pass, the same for the same seed), so that a long log at a high
    rate fits in memory: the channel of a measurement takes some kB while it is made.

    ``tags``: several tags on the robot (a ``tags.csv`` table, or an (n, 3) array of body-frame
    x forward, y left and height z, named "1" ... "n"); the round robin then runs over every anchor
    of the first tag, then of the second, ... and the recording names them (``tags.csv``, a ranges
    column ``tag_id``). None: one tag at the robot's centre, at the scenario's tag height.

    ``path`` ``static`` or ``flight`` (``UNWHEELED``): one tag without wheels under it, standing in
    the grid's middle or flying (:func:`fly`, at the robot's speed); the recording has no odometry
    and does not say the tag's height."""
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if path not in PATHS:
        raise ValueError(f"unknown path {path!r} (known: {', '.join(PATHS)})")
    wheeled = path not in UNWHEELED
    if not wheeled and tags is not None:
        raise ScenarioError(f"--path {path} carries one tag: several tags (--tags) ride on a robot")
    s_day, s_path, s_odo, s_meas, s_mocap = np.random.SeedSequence(seed).spawn(5)
    wps = waypoints(sc, path, np.random.default_rng(s_path))
    truth = drive(wps, sc.robot.speed, duration) if wheeled else fly(wps, sc.robot.speed, duration)
    if wheeled:
        truth["z"] = np.full(len(truth["t"]), sc.robot.tag_height)
    dt = truth["t"][1]

    # Wheel odometry: per-wheel radius errors and a wheel-base error make dead reckoning drift.
    odo_rng = np.random.default_rng(s_odo)
    b_nominal = sc.robot.wheel_base
    b_true = b_nominal * (1 + odo_rng.normal(0, 0.02))
    scale_r, scale_l = 1 + odo_rng.normal(0, 0.01, 2)
    vr_true = truth["v"] + truth["omega"] * b_true / 2
    vl_true = truth["v"] - truth["omega"] * b_true / 2
    step = int(round(1 / (odom_hz * dt)))
    t_odo = truth["t"][step::step]
    # Each row reports the mean wheel speeds over the interval that ends at its time.
    csum_r = np.concatenate([[0], np.cumsum(vr_true[:-1])])
    csum_l = np.concatenate([[0], np.cumsum(vl_true[:-1])])
    idx = np.arange(step, len(truth["t"]), step)
    mean_r = (csum_r[idx] - csum_r[idx - step]) / step
    mean_l = (csum_l[idx] - csum_l[idx - step]) / step
    noise = 0.005
    odometry = make_table(
        ODOMETRY,
        t=t_odo,
        v_right=mean_r * scale_r + odo_rng.normal(0, noise, len(idx)),
        v_left=mean_l * scale_l + odo_rng.normal(0, noise, len(idx)),
        wheel_base=np.full(len(idx), b_nominal),
        var_right=np.full(len(idx), noise**2),
        var_left=np.full(len(idx), noise**2),
    )

    # Ranges, round robin over the anchors (and the tags).
    n_a = len(sc.anchors)
    t_twr = np.arange(0.05, duration, 1.0 / twr_rate_hz)
    slot = np.arange(len(t_twr))
    aidx = slot % n_a
    if tags is not None and not isinstance(tags, Table):
        arms = np.atleast_2d(np.asarray(tags, float))
        tags = make_table(TAGS, tag_id=[str(k + 1) for k in range(len(arms))], x=arms[:, 0], y=arms[:, 1], z=arms[:, 2])
    arms = tag_arms(tags, sc.robot.tag_height)
    tidx = (slot // n_a) % len(arms)
    th = np.interp(t_twr, truth["t"], truth["theta"])
    c, s = np.cos(th), np.sin(th)
    lx, ly = arms[tidx, 0], arms[tidx, 1]
    positions = np.column_stack(
        [
            np.interp(t_twr, truth["t"], truth["x"]) + c * lx - s * ly,
            np.interp(t_twr, truth["t"], truth["y"]) + s * lx + c * ly,
            arms[tidx, 2] if wheeled else np.interp(t_twr, truth["t"], truth["z"]),
        ]
    )
    sim = Simulator(sc, make_day(sc, int(np.random.default_rng(s_day).integers(2**31))))
    if measure_block is None or len(t_twr) <= measure_block:
        m = sim.measure(aidx, positions, np.random.default_rng(s_meas), full_cir)
    else:
        starts = range(0, len(t_twr), measure_block)
        parts = [
            sim.measure(
                aidx[a : a + measure_block], positions[a : a + measure_block], np.random.default_rng(s), full_cir
            )
            for a, s in zip(starts, s_meas.spawn(len(starts)), strict=True)
        ]
        m = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    ranges, cir, lost = _range_table(t_twr, aidx, sc, m, None if tags is None else {"tag_id": tags.tag_id[tidx]})
    if sc.radio.outlier_rate > 0:
        ranges = _with_outliers(ranges, sc.radio, np.random.default_rng(np.random.SeedSequence(seed).spawn(6)[5]))

    # Motion capture: millimetre position noise, a fraction of a degree in yaw.
    mc_rng = np.random.default_rng(s_mocap)
    step = int(round(1 / (mocap_hz * dt)))
    sel = np.arange(0, len(truth["t"]), step)
    gt = make_table(
        GROUND_TRUTH,
        t=truth["t"][sel],
        x=truth["x"][sel] + mc_rng.normal(0, 0.001, len(sel)),
        y=truth["y"][sel] + mc_rng.normal(0, 0.001, len(sel)),
        z=truth["z"][sel] + mc_rng.normal(0, 0.001, len(sel)),
        yaw=np.angle(np.exp(1j * (truth["theta"][sel] + mc_rng.normal(0, np.radians(0.2), len(sel))))),
    )
    meta = _scenario_meta(
        sc,
        seed,
        "trajectory",
        path=path,
        duration_s=duration,
        lost_measurements=lost,
        person_in_room=sim.day.person is not None,
        cir_length=int(cir.shape[1]),
    )
    if wheeled:
        meta["odometry_truth"] = {"wheel_base": b_true, "scale_right": scale_r, "scale_left": scale_l}
    else:
        del meta["tag_height"]  # as a tag on a stand or a drone's log comes: the height unsaid
    return Recording(
        anchors=_anchor_table(sc),
        ranges=ranges,
        odometry=odometry if wheeled else None,
        ground_truth=gt,
        cir=cir,
        meta=meta,
        tags=tags,
    )
