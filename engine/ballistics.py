"""Ballistic-limit statistics of a sweep: V50 from shots, the Recht-Ipson / Lambert-Jonas curve, the
absorbed energy (pure numpy/scipy; docs/ballistics.md gives the definitions and their sources).

- V50: every run (every ensemble member at every speed) is one shot, perforated or not. The
  probability of perforation is fitted by maximum likelihood as a probit, P = Phi((v - V50) / s),
  or a logistic, P = 1 / (1 + exp(-(v - V50) / s)) (the V50 practice of MIL-STD-662F and NIJ
  0101.06); V50's interval is the profile-likelihood one (the likelihood-ratio statistic against
  chi-squared with 1 degree of freedom, Wilks 1938). Separated shots (every stopped shot slower
  than every perforating one, or the two meeting at one speed) have no maximum-likelihood spread:
  the likelihood's supremum is reached as s -> 0. V50 is then the bracket's midpoint (or the shared
  speed) and its interval still the profile-likelihood one, with the spread free: few shots leave it
  wider than the bracket, or open.
- The residual-velocity curve v_r = a (v_i^p - v_bl^p)^(1/p) (Lambert & Jonas 1976; Recht & Ipson
  1963: p = 2, a = m_p / (m_p + m_plug)) fitted by weighted least squares on the perforated points,
  the covariance taken as absolute (scipy.optimize.curve_fit, absolute_sigma=True).
- Absorbed energy 0.5 M (v_i^2 - v_r^2) per point, u propagated to first order.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy import optimize, special, stats

LEVEL = 0.95  # confidence level of every interval here
# the likelihood-ratio threshold of a 95 % profile interval: the chi-squared 1-dof quantile (Wilks 1938)
CHI2_1 = float(stats.chi2.ppf(LEVEL, 1))
Z = float(stats.norm.ppf(0.5 + LEVEL / 2))  # 1.96: the two-sided normal quantile of a covariance interval
# u of a perforated point's residual velocity where none is stated (an uncalibrated discretisation):
# 1 m/s, about half the coarse preset's calibrated single-run u (docs/accuracy.md), so such points
# neither dominate the fit nor drop out of it. The fit states when it used it.
U_FLOOR = 1.0  # m/s
LINKS = ("probit", "logistic")
# The spread's search reaches S_MAX speed spans, far beyond the WALK spans that V50's interval is
# walked out to: so a profile that only flattens (few shots) is not cut into a bound by the cap.
S_MAX, WALK = 1e6, 1e3


# --- shots and the bracket -------------------------------------------------------------------

def _arrays(speeds: Sequence[float], perforated: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(speeds, dtype=float)
    y = np.asarray(perforated, dtype=bool)
    if v.shape != y.shape or v.ndim != 1:
        raise ValueError("shots: speeds and outcomes must be 1-D and of the same length")
    if not np.all(np.isfinite(v) & (v > 0.0)):
        raise ValueError("shots: every speed must be a finite number > 0 m/s")
    return v, y


def bracket(speeds: Sequence[float], perforated: Sequence[bool]) -> dict[str, Any]:
    """The bracket of the limit, m/s: the highest speed at which no shot perforated and the lowest at
    which every shot did (None where no speed is so); `ordered` is False when the first is not below
    the second (outcomes that do not grow with speed)."""
    v, y = _arrays(speeds, perforated)
    levels = np.unique(v)
    none = [float(s) for s in levels if not y[v == s].any()]
    every = [float(s) for s in levels if y[v == s].all()]
    lo = max(none) if none else None
    hi = min(every) if every else None
    return {"highest_without_perforation": lo, "lowest_all_perforated": hi,
            "ordered": lo is None or hi is None or lo < hi, "unit": "m/s"}


# --- V50 -------------------------------------------------------------------------------------

def _loglik(v: np.ndarray, y: np.ndarray, mu: float, log_s: float, link: str) -> float:
    """Bernoulli log-likelihood of the shots under P(perforate | v) (probit: Finney 1971; logistic)."""
    z = (v - mu) / math.exp(log_s)
    if link == "probit":
        lp, lq = special.log_ndtr(z), special.log_ndtr(-z)
    else:  # log sigmoid, written to stay finite for large |z|
        lp, lq = -np.logaddexp(0.0, -z), -np.logaddexp(0.0, z)
    return float(np.sum(np.where(y, lp, lq)))


_LOG_S_GRID = 49  # points of the coarse search over log s that the bounded search then polishes


def _best_log_s(v: np.ndarray, y: np.ndarray, mu: float, link: str, lo: float, hi: float) -> tuple[float, float]:
    """(max over log s of the log-likelihood at V50 = mu, the log s there): the profile likelihood.
    A grid over [lo, hi] first, so that an optimum at the bound s -> 0 (separated shots) or a second
    hump is not missed, then a bounded search between the best point's neighbours."""
    grid = np.linspace(lo, hi, _LOG_S_GRID)
    ll = [_loglik(v, y, mu, g, link) for g in grid]
    i = int(np.argmax(ll))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, _LOG_S_GRID - 1)]
    r = optimize.minimize_scalar(lambda ls: -_loglik(v, y, mu, ls, link), bounds=(a, b), method="bounded",
                                 options={"xatol": 1e-9})
    return (-float(r.fun), float(r.x)) if -r.fun >= ll[i] else (ll[i], float(grid[i]))


def _one_sided(v: np.ndarray, y: np.ndarray, link: str, perforated: bool) -> dict[str, Any]:
    """Every shot one outcome: the likelihood's supremum (1) is reached with V50 beyond the shots, so
    V50 has no estimate, only a bound: the speed past the slowest perforation (the fastest stop)
    where the profile likelihood, s free, falls by the chi2 threshold. Few shots never fall that far
    (even every P = 1/2 costs only 2 n log 2 for n shots: under 3.841 for n <= 2): no bound at 95 %."""
    edge = float(v.min()) if perforated else float(v.max())
    sign = 1.0 if perforated else -1.0  # from the slowest perforation up (the fastest stop down)
    scale = max(float(np.ptp(v)), 0.05 * edge)
    lo_ls, hi_ls = math.log(1e-6 * scale), math.log(S_MAX * scale)

    def excess(m: float) -> float:  # the supremum's log-likelihood is 0
        return -2.0 * _best_log_s(v, y, m, link, lo_ls, hi_ls)[0] - CHI2_1

    step, bound = 1e-9 * scale, None
    while step <= WALK * scale:  # walk until the statistic passes the threshold
        far = edge + sign * step
        if excess(far) > 0:
            bound = float(optimize.brentq(excess, *sorted((edge, far)), xtol=1e-9)) if step > 1e-9 * scale else edge
            break
        step *= 2.0
    which = "every shot perforated: V50 is below" if perforated else "no shot perforated: V50 is above"
    if bound is None or bound <= 0.0:
        return {"interval": [None, None],
                "method": f"no bound ({which.split(':')[0]}, too few shots to bound V50 at 95 %)"}
    return {"interval": [None, bound] if perforated else [bound, None],
            "method": f"bound ({which} {bound:.4g} m/s at 95 %)"}


def v50_fit(speeds: Sequence[float], perforated: Sequence[bool], link: str = "probit") -> dict[str, Any]:
    """V50 (m/s) of the shots with its 95 % interval and how it was obtained (see the module doc).
    `v50` is None where the shots do not bound it (all perforated or none); the interval's bound is
    None on a side the data leave open at 95 %."""
    if link not in LINKS:
        raise ValueError(f"link '{link}' is unknown (allowed: {', '.join(LINKS)})")
    v, y = _arrays(speeds, perforated)
    n, k = len(v), int(y.sum())
    out: dict[str, Any] = {"shots": n, "perforating_shots": k, "link": link, "level": LEVEL, "unit": "m/s",
                           "spread": None}
    if n == 0:
        return {**out, "v50": None, "interval": [None, None], "method": "none (no shots)"}
    if k == 0 or k == n:
        return {**out, "v50": None, **_one_sided(v, y, link, perforated=k == n)}
    levels = np.unique(v)
    if levels.size == 1:  # both outcomes at one speed: any spread fits them, so nothing bounds V50
        return {**out, "v50": float(levels[0]), "interval": [None, None],
                "method": "one speed with both outcomes: V50 near it, but the shots bound it on neither side at 95 %"}
    top_stop, low_perf = float(v[~y].max()), float(v[y].min())
    span = float(np.ptp(v))
    spread: float | None
    if top_stop <= low_perf:
        # separated (completely, or at one shared speed): the likelihood's supremum is reached as s -> 0
        # (Albert & Anderson 1984), so no spread is estimated; the profile over s still bounds V50
        gap = float(np.min(np.diff(levels)))
        lo_ls, hi_ls = math.log(1e-6 * gap), math.log(S_MAX * span)
        if top_stop < low_perf:
            mu_hat, width = 0.5 * (top_stop + low_perf), 0.5 * (low_perf - top_stop)
            est = mu_hat
            method = "bracket (separated): V50 the midpoint of the outcomes' bracket"
        else:
            q = float(y[v == top_stop].mean())
            # where P(shared speed) = its perforated share at the smallest s searched (probit or logistic)
            z = float(special.ndtri(q)) if link == "probit" else math.log(q / (1.0 - q))
            mu_hat, width, est = top_stop - math.exp(lo_ls) * z, gap, top_stop
            method = f"bracket (separated at {top_stop:g} m/s): V50 the speed where both outcomes occur"
        method += "; the spread is not estimable, the profile-likelihood interval (chi2 1 dof) leaves it free"
        l_hat = _best_log_s(v, y, mu_hat, link, lo_ls, hi_ls)[0]
        spread = None
    else:
        # overlap: the maximum-likelihood estimate exists. Scale of the search: the overlap zone.
        width = max(top_stop - low_perf, 1e-6 * span)
        lo_ls, hi_ls = math.log(1e-4 * width), math.log(S_MAX * span)
        best = optimize.minimize(lambda p: -_loglik(v, y, p[0], p[1], link),
                                 x0=[0.5 * (top_stop + low_perf), math.log(0.5 * width)], method="Nelder-Mead",
                                 options={"xatol": 1e-9, "fatol": 1e-12, "maxiter": 4000})
        mu_hat = float(best.x[0])
        l_hat, ls_hat = _best_log_s(v, y, mu_hat, link, lo_ls, hi_ls)
        # polish mu on the profile (the 2-D simplex stops at its tolerance)
        r = optimize.minimize_scalar(lambda m: -_best_log_s(v, y, m, link, lo_ls, hi_ls)[0],
                                     bracket=(mu_hat - 0.1 * width, mu_hat + 0.1 * width), options={"xtol": 1e-12})
        if -r.fun > l_hat:
            mu_hat, l_hat = float(r.x), -float(r.fun)
            ls_hat = _best_log_s(v, y, mu_hat, link, lo_ls, hi_ls)[1]
        if ls_hat > hi_ls - 1.0:  # the best spread is the search's cap: outcomes that do not grow with speed
            return {**out, "v50": None, "interval": [None, None],
                    "method": "no increasing law fits (perforations at lower speeds than stops): no V50"}
        method = f"{link} maximum likelihood, profile-likelihood interval (chi2 1 dof)"
        spread, est = math.exp(ls_hat), mu_hat

    def excess(m: float) -> float:  # likelihood-ratio statistic minus its 95 % threshold
        return 2.0 * (l_hat - _best_log_s(v, y, m, link, lo_ls, hi_ls)[0]) - CHI2_1

    bounds: list[float | None] = []
    for sign in (-1.0, 1.0):
        step, edge = max(width, 1e-6 * span), None
        while step <= 2.0 * WALK * span:  # walk out until the statistic passes the threshold
            far = mu_hat + sign * step
            if excess(far) > 0:
                edge = float(optimize.brentq(excess, *sorted((mu_hat, far)), xtol=1e-9))
                break
            step *= 2.0  # past WALK spans the profile only flattens: the data do not bound V50 there
        bounds.append(edge if edge is None or edge > 0.0 else None)  # a bound at or below 0 m/s bounds nothing
    if bounds == [None, None]:
        method += "; the interval is open (the shots do not bound V50 on either side at 95 %)"
    elif None in bounds:
        method += "; the interval is open on one side (the shots do not bound V50 there at 95 %)"
    return {**out, "v50": est, "interval": bounds, "method": method, "spread": spread}


def shots_of(points: Sequence[dict]) -> tuple[list[float], list[bool]]:
    """The shots of a curve's points (each with `impact_velocity`, `members`, `perforated_members` and
    optionally `undecided_members`, runs that reached the cap undecided: no shot)."""
    v: list[float] = []
    y: list[bool] = []
    for p in points:
        n, k = int(p["members"]) - int(p.get("undecided_members") or 0), int(p["perforated_members"])
        v += [float(p["impact_velocity"])] * n
        y += [True] * k + [False] * (n - k)
    return v, y


# --- the residual-velocity curve ---------------------------------------------------------------

def lambert_jonas(v_i: np.ndarray, a: float, p: float, v_bl: float) -> np.ndarray:
    """v_r = a (v_i^p - v_bl^p)^(1/p) above v_bl, 0 below (Lambert & Jonas 1976), m/s."""
    d = np.clip(np.asarray(v_i, dtype=float) ** p - v_bl**p, 0.0, None)
    return a * d ** (1.0 / p)


def _recht_ipson(v_i: np.ndarray, a: float, v_bl: float) -> np.ndarray:
    """v_r = a (v_i^2 - v_bl^2)^(1/2) (Recht & Ipson 1963), m/s."""
    return lambert_jonas(v_i, a, 2.0, v_bl)


def _cautions(a: float, se_a: float, p: float, p_at_bound: bool, floored: int, points: int) -> list[str]:
    """What makes a fitted curve unfit to read beyond its points, in words (empty: nothing)."""
    out = []
    if a > 1.0:  # a = m_p / (m_p + m_plug) <= 1 (Recht & Ipson 1963): more would exit faster than it came
        out.append(f"a = {a:.3g} +- {se_a:.2g} exceeds 1 (m_p / (m_p + m_plug) <= 1): at high speed the fitted "
                   f"curve leaves faster than it came; read it only between its points")
    if p_at_bound:
        out.append(f"p = {p:.3g} sits at a bound of its search: its standard error means nothing")
    if floored == points:
        out.append(f"every point's residual velocity has no stated u (uncalibrated lattice): each was given "
                   f"{U_FLOOR:g} m/s, so v_bl's interval reflects that assumption, not the lattice's error")
    return out


def recht_ipson_fit(v_i: Sequence[float], v_r: Sequence[float], u: Sequence[float | None],
                    free_p_min_points: int = 4) -> dict[str, Any]:
    """Weighted least-squares fit of v_r = a (v_i^p - v_bl^p)^(1/p) to perforated points (m/s), each
    weighted by 1/u^2 (u None: U_FLOOR). a, p, v_bl are free with at least `free_p_min_points` points
    (one degree of freedom left), else p = 2 is fixed (Recht & Ipson 1963) and a, v_bl are fitted
    (from 2 points). Standard errors from the absolute covariance; residuals v_r - fit."""
    x = np.asarray(v_i, dtype=float)
    yv = np.asarray(v_r, dtype=float)
    floored = [k for k, s in enumerate(u) if s is None or not s > 0]
    sig = np.array([U_FLOOR if (s is None or not s > 0) else float(s) for s in u])
    base: dict[str, Any] = {"points": int(len(x)), "unit": "m/s", "u_floor": U_FLOOR,
                            "points_at_u_floor": len(floored)}
    if len(x) < 2:
        return {**base, "fitted": False, "reason": f"{len(x)} perforated point(s): at least 2 are needed"}
    v_top = float(x.min()) * (1.0 - 1e-9)  # v_bl must lie below every perforated point
    a0 = float(np.clip(np.max(yv / x), 0.05, 1.5))
    free = len(x) >= free_p_min_points
    attempts = ([True] if free else []) + [False]
    last_error = ""
    for free_p in attempts:
        try:
            f: Callable[..., np.ndarray]
            if free_p:
                f = lambert_jonas
                p0 = [a0, 2.0, 0.5 * v_top]
                lo, hi = [1e-6, 1.0, 0.0], [10.0, 20.0, v_top]
            else:
                f = _recht_ipson
                p0, lo, hi = [a0, 0.5 * v_top], [1e-6, 0.0], [10.0, v_top]
            # try a few starting points for v_bl: the least squares of this model have local minima
            best = None
            for frac in (0.5, 0.8, 0.95, 0.2):
                p_start = list(p0)
                p_start[-1] = frac * v_top
                try:
                    popt, pcov = optimize.curve_fit(f, x, yv, p0=p_start, sigma=sig, absolute_sigma=True,
                                                    bounds=(lo, hi), method="trf", x_scale="jac",
                                                    ftol=1e-15, xtol=1e-15, gtol=1e-15, max_nfev=20000)
                except (RuntimeError, ValueError):
                    continue
                chi2 = float(np.sum(((yv - f(x, *popt)) / sig) ** 2))
                if best is None or chi2 < best[2]:
                    best = (popt, pcov, chi2)
            if best is None:
                raise RuntimeError("no starting point converged")
            popt, pcov, chi2 = best
            se = np.sqrt(np.clip(np.diag(pcov), 0.0, None))
            if not np.all(np.isfinite(se)):
                raise RuntimeError("singular covariance")
        except RuntimeError as e:
            last_error = str(e)
            continue
        if free_p:
            a, p, v_bl = (float(t) for t in popt)
            se_a, se_p, se_v = (float(t) for t in se)
            how = "a, p, v_bl free (Lambert & Jonas 1976)"
        else:
            (a, v_bl), p = (float(t) for t in popt), 2.0
            se_a, se_v = (float(t) for t in se)
            se_p = None
            why = (f"{len(x)} perforated points (fewer than {free_p_min_points})" if not free
                   else f"the free-p fit failed ({last_error})")
            how = f"p = 2 fixed (Recht & Ipson 1963), a and v_bl free: {why}"
        fit = lambert_jonas(x, a, p, v_bl)
        dof = len(x) - len(popt)
        p_at_bound = bool(free_p and (p <= lo[1] * (1 + 1e-6) or p >= hi[1] * (1 - 1e-6)))
        return {**base, "fitted": True, "method": how, "a": a, "p": p, "v_bl": v_bl,
                "a_u": se_a, "p_u": se_p, "v_bl_u": se_v,
                "v_bl_interval": [max(v_bl - Z * se_v, 0.0), v_bl + Z * se_v],  # a limit is >= 0 m/s
                "residuals": [float(t) for t in yv - fit], "chi2": chi2, "dof": dof,
                "v_bl_at_bound": bool(v_bl >= v_top * (1 - 1e-6) or v_bl <= 0.0),
                "p_at_bound": p_at_bound, "cautions": _cautions(a, se_a, p, p_at_bound, len(floored), len(x))}
    return {**base, "fitted": False, "reason": f"the fit did not converge ({last_error})"}


def limit_agreement(v50: dict[str, Any], ri: dict[str, Any]) -> dict[str, Any]:
    """Whether v_bl of the curve fit and V50 agree: their 95 % intervals overlap (an open side of
    V50's interval overlaps everything on that side)."""
    if not ri.get("fitted") or v50.get("v50") is None:
        return {"compared": False, "agree": None, "note": "V50 or v_bl is not available"}
    lo, hi = v50["interval"]
    blo, bhi = ri["v_bl_interval"]
    agree = (lo is None or bhi >= lo) and (hi is None or blo <= hi)
    note = ("v_bl and V50 agree within their 95 % intervals" if agree else
            f"v_bl = {ri['v_bl']:.2f} +- {Z * ri['v_bl_u']:.2f} m/s and V50 = {v50['v50']:.2f} m/s "
            f"(interval {lo}, {hi}) disagree beyond their 95 % intervals")
    return {"compared": True, "agree": bool(agree), "note": note}


# --- energy ----------------------------------------------------------------------------------

def absorbed_energy(mass: float, v_i: float, v_end: float, u_end: float | None) -> tuple[float, float | None]:
    """(E, u_E), J: E = 0.5 M (v_i^2 - v_end^2), the projectile's kinetic energy lost (v_end its
    final speed); u_E = M |v_end| u_end to first order (v_i and M exact)."""
    e = 0.5 * mass * (v_i**2 - v_end**2)
    return e, (None if u_end is None else mass * abs(v_end) * u_end)
