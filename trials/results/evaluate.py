"""The evaluator: how an episode is scored and how rates are reported. It reads the truth (the
twin's object pose, or in the lab the perturbation the cameras measured) and nothing it returns
goes back to a policy.

- Lift: the object still held after the hold time and risen LIFT_RISE_M within the final
  grasp's lift-and-hold window (not over the whole episode: an object snagged on a finger
  after release rose 7-10 cm).
- Task-conditioned success, strict: lift and the executed grasp within 10 mm and 10 deg of the
  true task grasp. Beside it, where the true shape has a symmetry a perturbation can reach, the
  same modulo that symmetry.
- Intervals: Wilson for rates, bootstrap for mean probes; overall figures are the mean of the
  per-object figures, their intervals from a bootstrap within each object.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from dagrd.se2 import wrap_half_turn
from dagrd.types import Grasp

LIFT_RISE_M = 0.04  # the executor lifts 5 cm; the centre of mass must rise 4 cm of it
TASK_POS_TOL, TASK_YAW_TOL = 0.010, math.radians(10.0)
UPRIGHT_TILT = math.radians(15.0)  # an object tilted more than this at the end is marked not upright
PERTURBATION_YAW = math.radians(45.0)  # the benchmark's yaw range (+-), the belief's support
BOOTSTRAP = 2000
REGISTRATION_MAX_RESIDUAL = 0.004  # m: a worse camera fit is not trusted as the lab's truth


def grasp_error(g, tg) -> tuple[float, float]:
    """Position (m) and yaw (rad, modulo a half turn: the gripper is symmetric) of g from tg."""
    return math.hypot(g.x - tg.x, g.y - tg.y), abs(float(wrap_half_turn(g.yaw - tg.yaw)))


def grasp_error_modulo_turn(g, tg, axis_xy, fold: int) -> tuple[float, float]:
    """The error of g from the nearest equivalent of tg under the object's symmetry about a
    vertical axis (``fold``: n-fold, 0 for every turn), as symmetric-object pose metrics do:
    the turned copy of tg nearest g, position and yaw each in units of its tolerance. Every
    turn: the best of the turn that lines the positions up (the radial distance from tg's
    circle, and the yaw left after that turn) and a 0.5-degree grid of turns, the unturned
    one included, so the figure is never worse than the strict one (near the axis the lining
    up turn can leave a large yaw error where a small turn leaves none)."""
    ax, ay = axis_xy

    def score(err):
        return (err[0] / TASK_POS_TOL) ** 2 + (err[1] / TASK_YAW_TOL) ** 2

    candidates = []
    if fold == 0:
        r_tg, r_g = math.hypot(tg.x - ax, tg.y - ay), math.hypot(g.x - ax, g.y - ay)
        if r_tg < 1e-9 or r_g < 1e-9:  # one of them on the axis: some turn matches the yaw
            return abs(r_g - r_tg), 0.0
        turn = math.atan2(g.y - ay, g.x - ax) - math.atan2(tg.y - ay, tg.x - ax)
        candidates.append((abs(r_g - r_tg), abs(float(wrap_half_turn(g.yaw - tg.yaw - turn)))))
    steps = 720 if fold == 0 else fold
    for k in range(steps):
        a = 2 * math.pi * k / steps
        c, s = math.cos(a), math.sin(a)
        x, y = tg.x - ax, tg.y - ay
        candidates.append(grasp_error(g, Grasp(ax + c * x - s * y, ay + s * x + c * y, tg.z, tg.yaw + a, tg.width)))
    return min(candidates, key=score)


def scored_fold(fold: int, yaw_range: float = PERTURBATION_YAW) -> int:
    """The symmetry the modulo figure uses: a turn the perturbation can reach (within twice its
    yaw range), or every turn. A phone's half turn is never confused within +-45 deg: 1."""
    if fold == 0 or (fold > 1 and 2 * math.pi / fold <= 2 * yaw_range + 1e-9):
        return fold
    return 1


def lift_window_rise(heights: list[tuple[float, float]], window: tuple[float, float] | None, rest: float) -> float:
    """The highest rise of the centre of mass above ``rest`` among (time, height) samples inside
    the final grasp's lift-and-hold ``window``; 0 when no lift was tried."""
    if window is None:
        return 0.0
    t0, t1 = window
    inside = [h for t, h in heights if t0 - 1e-9 <= t <= t1 + 1e-9]
    return max(inside) - rest if inside else 0.0


def lift_success(held: bool, rise: float) -> bool:
    return bool(held and rise >= LIFT_RISE_M)


def score_episode(g: Grasp, tg: Grasp, *, lift: bool, axis_xy, fold: int) -> dict:
    """The evaluator's fields of an episode record: executed grasp ``g`` against the true task
    grasp ``tg``; ``axis_xy`` and ``fold``: the object's symmetry axis and its n-fold symmetry."""
    pos, yaw = grasp_error(g, tg)
    strict = lift and pos <= TASK_POS_TOL and yaw <= TASK_YAW_TOL
    out = {"lift_success": lift, "task_success": strict, "grasp_error": {"pos_m": pos, "yaw_rad": yaw}}
    fold = scored_fold(fold)
    if fold != 1:
        pos_s, yaw_s = grasp_error_modulo_turn(g, tg, axis_xy, fold)
        out["grasp_error_modulo_turn"] = {"pos_m": pos_s, "yaw_rad": yaw_s, "fold": fold}
        out["task_success_symmetric"] = lift and pos_s <= TASK_POS_TOL and yaw_s <= TASK_YAW_TOL
    return out


def tilt(up_z: float) -> float:
    """The angle (rad) of the object's vertical axis from the world's, from its z component."""
    return math.acos(max(-1.0, min(1.0, up_z)))


# ----- intervals ---------------------------------------------------------------------------------
def wilson(k: int, n: int, conf: float = 0.95) -> list[float] | None:
    """Wilson score interval of a rate k/n (scipy's, beside the McNemar test's binomtest)."""
    if n == 0:
        return None
    from scipy.stats import binomtest  # imported where used: scipy.stats takes 0.4 s, and every process imports this module

    ci = binomtest(k, n).proportion_ci(confidence_level=conf, method="wilson")
    p = k / n
    return [min(p, float(ci.low)), max(p, float(ci.high))]  # rounding never leaves p outside


def bootstrap_mean(values, seed: int = 0, conf: float = 0.95) -> list[float] | None:
    """Percentile bootstrap interval of a mean (scipy's)."""
    v = np.asarray([x for x in values if x is not None], float)
    if len(v) == 0:
        return None
    if len(v) == 1 or np.all(v == v[0]):  # every resample has the same mean
        return [float(v[0]), float(v[0])] if len(v) == 1 else [float(v.mean())] * 2
    from scipy.stats import bootstrap

    res = bootstrap((v,), np.mean, n_resamples=BOOTSTRAP, confidence_level=conf, method="percentile",
                    rng=np.random.default_rng(seed), vectorized=True)
    return [float(res.confidence_interval.low), float(res.confidence_interval.high)]


def overall_interval(groups: list[np.ndarray], seed: int = 0, conf: float = 0.95, lifted: list | None = None):
    """Interval of the mean of per-object means, resampling episodes within each object (a
    stratified bootstrap, which scipy.stats.bootstrap does not do: written here).
    ``lifted``: per object, a mask of the episodes a value counts in (mean probes over lifts)."""
    groups = [np.asarray(g, float) for g in groups]
    if not groups or any(len(g) == 0 for g in groups):
        return None
    rng = np.random.default_rng(seed)
    means = []
    for k, g in enumerate(groups):
        idx = rng.integers(0, len(g), (BOOTSTRAP, len(g)))
        if lifted is None:
            means.append(g[idx].mean(axis=1))
            continue
        m = np.asarray(lifted[k], bool)[idx]
        cnt = m.sum(axis=1)
        s = np.where(m, g[idx], 0.0).sum(axis=1)
        means.append(np.where(cnt > 0, s / np.maximum(cnt, 1), np.nan))
    stack = np.vstack(means)
    seen = np.isfinite(stack)
    # a resample in which no object lifted anything has no mean: it is dropped below
    total = np.where(seen.any(0), np.where(seen, stack, 0.0).sum(0) / np.maximum(seen.sum(0), 1), np.nan)
    total = total[np.isfinite(total)]
    if len(total) == 0:
        return None
    a = (1 - conf) / 2
    return [float(np.quantile(total, a)), float(np.quantile(total, 1 - a))]


def paired(records: list[dict], a: str, b: str, key: str = "task_success") -> dict | None:
    """Method ``a`` against ``b`` on the episodes both ran (same object, seed and episode):
    the difference of their rates with a paired bootstrap interval, and the exact McNemar
    test on the episodes where they disagree."""
    by = defaultdict(dict)
    for r in records:
        if r["method"] in (a, b):
            by[(r["object"], r.get("seed"), r["episode"])][r["method"]] = bool(r[key])
    pairs = [(v[a], v[b]) for v in by.values() if a in v and b in v]
    if not pairs:
        return None
    x = np.array(pairs, float)
    d = x[:, 0] - x[:, 1]
    a_only, b_only = int(np.sum(d > 0)), int(np.sum(d < 0))
    from scipy.stats import binomtest

    p = 1.0 if a_only + b_only == 0 else float(binomtest(a_only, a_only + b_only, 0.5).pvalue)
    return {"a": a, "b": b, "metric": key, "episodes": len(pairs), "a_rate": float(x[:, 0].mean()),
            "b_rate": float(x[:, 1].mean()), "difference": float(d.mean()), "difference_ci95": bootstrap_mean(d),
            "a_only": a_only, "b_only": b_only, "p_mcnemar": p}


# ----- the truth by camera (dagrd.registration measures it) ---------------------------------------
def registration_error(measured: dict, truth: dict, fold: int) -> dict:
    """How far the measured displacement is from the true one: the position of the pivot's image
    and the yaw, the yaw modulo the shape's symmetry (every turn: yaw is not resolvable, None)."""
    pos = math.hypot(measured["dx_m"] - truth["dx_m"], measured["dy_m"] - truth["dy_m"])
    dyaw = measured["dyaw_rad"] - truth["dyaw_rad"]
    if fold == 0:
        yaw = None
    else:
        period = 2 * math.pi / max(fold, 1)
        yaw = abs((dyaw + period / 2) % period - period / 2)
    return {"pos_m": pos, "yaw_rad": yaw}
