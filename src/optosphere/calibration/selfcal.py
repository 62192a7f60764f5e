"""Installation errors without a reference: the sensors' own redundancy (joint ML, Gauss-Newton).

Every sample gives ``2N`` readings ``y_ni = E_i H_i phi_n + noise`` for 3 unknowns
``phi_n``; the installation parameters ``p`` (``theta_i``, or ``theta_i, kx_i, ky_i``)
are shared by all samples.  The maximum-likelihood estimate minimises
``sum_n sum_i w_ni |y_ni - E_i(p) H_i phi_n|^2`` over ``p`` and all ``phi_n``.

Variable projection: for given ``p`` the best ``phi_n`` is the weighted LS increment
(paper eq. 7), so the gradient with respect to ``phi`` vanishes and the Gauss-Newton step
for ``p`` is ``S dp = g`` with the Schur complement (the ``phi`` eliminated)::

    S = sum_n [ J_pn^T W J_pn - (J_pn^T W B) (B^T W B)^-1 (B^T W J_pn) ],   g = sum_n J_pn^T W r_n

``S`` is also the Fisher information of ``p`` with the increments unknown, so its inverse
is the Cramér-Rao covariance.  Its null space is what the data cannot tell: for the full
model always a common scale of all sensors (``phi -> s phi``, ``E_i -> E_i / s`` leaves
every reading unchanged); on special layouts or poor motion more.  Such directions are
held by an explicit gauge instead of being filled with noise.

Cost per iteration is linear in the log's length (vectorised, in chunks of rows); a few
iterations suffice because the problem is nearly linear around the designed values.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry.sensor_model import installation_jacobian, installation_matrix

__all__ = ["SelfCalibration", "self_calibrate", "prefix_history", "MODELS", "PARAM_KINDS"]

MODELS = ("misalignment", "full")
#: Parameters per sensor of each model, in this order.
PARAM_KINDS = {"misalignment": ("theta",), "full": ("theta", "kx", "ky")}

_CHUNK = 20_000  # rows per vectorised block (bounds memory on long logs)
_NULL_REL = 1e-9  # eigenvalue / largest eigenvalue below which a direction is structurally null


@dataclass
class SelfCalibration:
    """Result of :func:`self_calibrate`.

    Attributes
    ----------
    theta_rad : (N,)
    scale : (N, 2)
    cov : (P, P)
        Gauge-fixed Cramér-Rao covariance of the parameters (order: ``param_names``),
        including the variance along weakly determined directions that were held fixed.
    fisher : (P, P)
        Fisher information ``S`` at the solution (before the gauge).
    param_names : list of str, length P, e.g. ``"s1.theta"``
    phi : (n, 3)
        Increments with the identified installation, rad; NaN where unsolvable.
    iterations : int
    converged : bool
    history_theta_rad : (iterations + 1, N)
        ``theta`` at the start and after every Gauss-Newton step.
    history_scale : (iterations + 1, N, 2)
    unobservable : list of str
        One line per direction that was fixed by a gauge, saying which and how.
    eigenvalues : (P,)
        Of the Fisher information, ascending.
    chi2_dof : float
        Weighted residual sum of squares per degree of freedom (1 if the noise model fits).
    """

    theta_rad: np.ndarray
    scale: np.ndarray
    cov: np.ndarray
    fisher: np.ndarray
    param_names: list
    phi: np.ndarray
    iterations: int
    converged: bool
    history_theta_rad: np.ndarray
    history_scale: np.ndarray
    unobservable: list = field(default_factory=list)
    eigenvalues: np.ndarray | None = None
    chi2_dof: float = float("nan")


def _increments(B: np.ndarray, w: np.ndarray, y: np.ndarray, info_floor: float):
    """Weighted LS increments (paper eq. 7) of a block of rows; unsolvable rows -> NaN."""
    V = np.einsum("ni,iak,ial->nkl", w, B, B, optimize=True)
    b = np.einsum("ni,iak,nia->nk", w, B, y, optimize=True)
    ok = np.linalg.eigvalsh(V)[:, 0] > info_floor
    phi = np.full(b.shape, np.nan)
    Vinv = np.zeros_like(V)
    if ok.any():
        Vinv[ok] = np.linalg.inv(V[ok])
        phi[ok] = np.einsum("nkl,nl->nk", Vinv[ok], b[ok])
    return phi, Vinv, ok


def _normal_equations(theta, scale, H, y, w, q, info_floor, snapshots=None):
    """Schur complement ``S``, gradient ``g``, chi^2, increments, for the current parameters.

    ``snapshots`` (sorted row counts): also return ``S`` and ``g`` of the first ``k`` rows
    for each ``k`` (the sums are over rows, so prefixes cost nothing extra).
    """
    n, N = w.shape
    P = N * q
    cuts = np.arange(0, n, _CHUNK)
    if snapshots is not None:
        cuts = np.union1d(cuts, np.asarray(snapshots, int))
    cuts = np.union1d(cuts[(cuts >= 0) & (cuts < n)], [0])
    bounds = list(zip(cuts, list(cuts[1:]) + [n]))
    snap_set = set(int(k) for k in snapshots) if snapshots is not None else set()
    snaps: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    E = installation_matrix(theta, scale)  # (N, 2, 2)
    B = E @ H  # (N, 2, 3) reading per rotation
    dE = installation_jacobian(theta, scale)[:, :q]  # (N, q, 2, 2)
    U = np.zeros((N, q, q))
    g = np.zeros((N, q))
    S_red = np.zeros((P, P))
    chi2 = 0.0
    rows = 0
    phi_all = np.full((n, 3), np.nan)
    for s, e in bounds:
        sl = slice(s, e)
        yb, wb = y[sl], w[sl]
        phi, Vinv, ok = _increments(B, wb, yb, info_floor)
        phi_all[sl] = phi
        wb = np.where(ok[:, None], wb, 0.0)  # rows that cannot be solved carry no information
        ph = np.where(ok[:, None], phi, 0.0)
        m = np.einsum("iak,nk->nia", H, ph)  # ideal readings
        r = yb - np.einsum("iab,nib->nia", E, m)
        J = np.einsum("iqab,nib->niqa", dE, m)  # d reading / d p
        U += np.einsum("ni,niqa,nira->iqr", wb, J, J, optimize=True)
        g += np.einsum("ni,niqa,nia->iq", wb, J, r, optimize=True)
        Wn = np.einsum("ni,niqa,iak->niqk", wb, J, B, optimize=True).reshape(len(wb), P, 3)
        T = Wn @ Vinv
        S_red += np.tensordot(T, Wn, axes=([0, 2], [0, 2]))
        chi2 += float(np.einsum("ni,nia,nia->", wb, r, r))
        rows += int(ok.sum())
        if e in snap_set:
            snaps[e] = (_assemble(S_red, U, q), g.reshape(P).copy())
    S = _assemble(S_red, U, q)
    if snapshots is not None:
        return S, g.reshape(P), chi2, rows, phi_all, snaps
    return S, g.reshape(P), chi2, rows, phi_all


def _assemble(S_red, U, q):
    """``S = blockdiag(U_i) - sum_n W_n V_n^-1 W_n^T``, symmetrised."""
    S = -S_red
    for i in range(len(U)):
        S[i * q:(i + 1) * q, i * q:(i + 1) * q] += U[i]
    return 0.5 * (S + S.T)


def _gauge(S, theta, scale, q, names, max_sigma, prior_note):
    """Observable subspace of ``S``, the projector of the gauge, and what was fixed.

    Two kinds of direction are fixed.  *Null* ones (eigenvalue ~0: the readings are exactly
    invariant along them, e.g. the common scale) are a gauge: a convention, excluded from
    the covariance.  *Weak* ones (the data determine them worse than ``max_sigma``) are
    held at the starting values rather than filled with noise, but their uncertainty is
    real: ``weak_cov`` (the data's variance along them) belongs in the parameters' 1-sigma.

    Returns ``(Sinv_obs, Pi, messages, eigenvalues, weak_cov)``: the pseudo-inverse on the
    observable eigen-directions, the projector ``Pi = I - N (C N)^-1 C`` that makes a step
    satisfy the gauge constraints ``C dp = 0``, one line per fixed direction, the
    eigenvalues of ``S`` and the covariance (P, P) along the weak directions.
    """
    P = S.shape[0]
    lam, V = np.linalg.eigh(S)
    lam_max = max(lam[-1], 1e-300)
    exact = lam <= _NULL_REL * lam_max
    weak = ~exact & (lam <= 1.0 / max_sigma**2)
    null = exact | weak
    obs = ~null
    Sinv = (V[:, obs] / lam[obs]) @ V[:, obs].T
    weak_cov = (V[:, weak] / lam[weak]) @ V[:, weak].T
    Nn = V[:, null]
    msgs: list[str] = []
    if Nn.shape[1] == 0:
        return Sinv, np.eye(P), msgs, lam, weak_cov
    N = len(theta)
    idx_theta = np.arange(N) * q
    u_scale = np.zeros(P)
    if q == 3:
        u_scale[np.arange(N) * q + 1] = scale[:, 0]
        u_scale[np.arange(N) * q + 2] = scale[:, 1]
        u_scale /= np.linalg.norm(u_scale)
    u_rot = np.zeros(P)
    u_rot[idx_theta] = 1.0 / np.sqrt(N)
    basis, constraints = [], []
    rest = Nn
    for u, kind in ((u_scale, "scale"), (u_rot, "rotation")):
        if not u.any() or rest.shape[1] == 0:
            continue
        if np.linalg.norm(rest.T @ u) > 0.999:  # u lies in the (remaining) null space
            basis.append(u)
            if kind == "scale":
                c = np.zeros(P)
                c[np.arange(N) * q + 1] = c[np.arange(N) * q + 2] = 1.0 / (2 * N)
                constraints.append(c)
                msgs.append(
                    f"a common scale of all sensors cannot be identified without a reference (it trades against "
                    f"the size of the rotations): fixed the mean of all scale factors at {np.mean(scale):.6g} "
                    f"({prior_note}); rotation angles measured with this calibration inherit that assumption")
            else:
                constraints.append(u_rot)
                msgs.append(
                    "a common turn of all sensors about their optical axes cannot be identified on this layout "
                    f"with this motion: fixed the mean misalignment at {np.degrees(np.mean(theta)):.6g} deg ({prior_note})")
            # Remove u from the remaining null space.
            rest = rest - np.outer(u, u @ rest)
            U_, sv, _ = np.linalg.svd(rest, full_matrices=False)
            rest = U_[:, sv > 0.5]
    sigs = [1.0 / np.sqrt(max(float(v @ S @ v), 1e-300)) for v in rest.T]
    if rest.shape[1] > 3:  # a poor motion: say it once
        unseen = sum(sg > 1e6 for sg in sigs)
        how = ("not determined at all" if unseen == len(sigs)
               else f"determined only to 1σ = {min(sigs):.3g} .. {max(sigs):.3g} (worse than {max_sigma:g})"
               + (f", {unseen} of them not at all" if unseen else ""))
        msgs.append(f"{rest.shape[1]} combinations of the parameters are {how}: the motion does not excite them "
                    f"(e.g. turns about one axis only, or no motion); held at {prior_note}, the 1σ of the "
                    "parameters involved includes this")
    for k in range(rest.shape[1]):
        v = rest[:, k]
        if rest.shape[1] <= 3:
            top = np.argsort(-np.abs(v))[:4]
            combo = " ".join(f"{v[j]:+.2f}*{names[j]}" for j in top if abs(v[j]) > 0.05)
            how = "not at all" if sigs[k] > 1e6 else f"only to 1σ = {sigs[k]:.3g}"
            msgs.append(f"the combination {combo} (+ smaller terms) is determined {how}: held at {prior_note} "
                        "(the 1σ of the parameters involved includes this)")
        basis.append(v)
        constraints.append(v)
    Nb = np.array(basis).T
    C = np.array(constraints)
    Pi = np.eye(P) - Nb @ np.linalg.solve(C @ Nb, C)
    return Sinv, Pi, msgs, lam, weak_cov


def self_calibrate(y, w, H, theta0_rad, scale0, *, model: str = "misalignment", max_iter: int = 25,
                   tol: float = 1e-6, max_sigma: float = 0.01, names=None,
                   prior_note: str = "the layout's values") -> SelfCalibration:
    """Joint ML of the increments and the installation errors from redundant sensors.

    Parameters
    ----------
    y : ndarray, shape (n, N, 2)
        Reported readings, mm (counts / counts_per_mm); anything where ``w == 0``.
    w : ndarray, shape (n, N)
        Weights ``1/sigma^2``, mm^-2; 0 for no reading.
    H : ndarray, shape (N, 2, 3)
        Sensitivities ``H_i`` (paper eq. 5), mm/rad.
    theta0_rad : ndarray, shape (N,)
        Starting misalignment (the designed one); also the gauge's reference.
    scale0 : ndarray, shape (N, 2)
        Starting scale factors; with ``model="misalignment"`` they are taken as known.
    model : {"misalignment", "full"}
    max_iter : int
    tol : float
        Converged when no parameter moves by more than ``tol`` times its 1-sigma.
    max_sigma : float
        A direction of the parameters whose 1-sigma would exceed this (rad for angles,
        relative for scales, taken as the same size) is declared unobservable and fixed.
    names : sequence of str, optional
        Sensor names, for messages.

    Returns
    -------
    SelfCalibration
    """
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    q = len(PARAM_KINDS[model])
    y = np.asarray(y, float)
    w = np.asarray(w, float)
    n, N = w.shape
    y = np.where((w > 0)[:, :, None], y, 0.0)
    names = list(names) if names is not None else [f"s{i + 1}" for i in range(N)]
    pnames = [f"{s}.{k}" for s in names for k in PARAM_KINDS[model]]
    theta = np.array(theta0_rad, float)
    scale = np.array(scale0, float)
    # Rows whose increment is unobservable: the same floor as the estimator, relative to the
    # information of a row with every sensor present.
    B0 = installation_matrix(theta, scale) @ H
    w_typ = np.array([np.median(w[:, i][w[:, i] > 0]) if (w[:, i] > 0).any() else 0.0 for i in range(N)])
    full_info = np.einsum("i,iak,ial->kl", w_typ, B0, B0)
    info_floor = 1e-10 * np.linalg.eigvalsh(full_info)[-1]
    hist_t, hist_k = [theta.copy()], [scale.copy()]
    converged = False
    it = 0
    while True:
        S, g, chi2, rows, phi = _normal_equations(theta, scale, H, y, w, q, info_floor)
        Sinv, Pi, msgs, lam, weak_cov = _gauge(S, theta, scale, q, pnames, max_sigma, prior_note)
        cov = Pi @ Sinv @ Pi.T
        step = Pi @ (Sinv @ g)
        sig = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        cov = cov + weak_cov
        moving = np.abs(step) > tol * np.where(sig > 0, sig, np.inf)
        if not moving.any():
            converged = True
            break
        if it >= max_iter:
            break
        it += 1
        st = step.reshape(N, q)
        theta = theta + st[:, 0]
        if q == 3:
            scale = scale + st[:, 1:]
        hist_t.append(theta.copy())
        hist_k.append(scale.copy())
    solved = np.isfinite(phi[:, 0])
    n_obs = 2 * int((w[solved] > 0).sum())
    dof = n_obs - 3 * rows - int(np.sum(np.diag(Pi @ Sinv @ S) > 0.5))
    return SelfCalibration(
        theta_rad=theta, scale=scale, cov=0.5 * (cov + cov.T), fisher=S, param_names=pnames, phi=phi,
        iterations=it, converged=converged, history_theta_rad=np.array(hist_t), history_scale=np.array(hist_k),
        unobservable=msgs, eigenvalues=lam, chi2_dof=chi2 / dof if dof > 0 else float("nan"),
    )


def prefix_history(y, w, H, result: SelfCalibration, ends, *, model: str, max_sigma: float = 0.01,
                   prior_note: str = "the layout's values"):
    """Estimates from the first ``k`` rows, for each ``k`` in ``ends``, to first order.

    One Gauss-Newton step from the full-log solution using only the first ``k`` rows:
    ``p_k = p + Pi_k S_k^+ g_k``, with ``S_k, g_k`` the Fisher information and gradient of
    those rows at the full solution.  Exact to first order in ``p_k - p`` (the problem is
    nearly linear at these error sizes), and one pass over the log for all ``k``.

    Returns
    -------
    theta_rad : (h, N)
    sigma_rad : (h, P) 1-sigma of every parameter, gauge-fixed
    scale : (h, N, 2)
    """
    q = len(PARAM_KINDS[model])
    y = np.where((np.asarray(w) > 0)[:, :, None], np.asarray(y, float), 0.0)
    N = w.shape[1]
    B0 = installation_matrix(result.theta_rad, result.scale) @ H
    w_typ = np.array([np.median(w[:, i][w[:, i] > 0]) if (w[:, i] > 0).any() else 0.0 for i in range(N)])
    info_floor = 1e-10 * np.linalg.eigvalsh(np.einsum("i,iak,ial->kl", w_typ, B0, B0))[-1]
    *_, snaps = _normal_equations(result.theta_rad, result.scale, H, y, w, q, info_floor, snapshots=ends)
    th, sg, sc = [], [], []
    for k in ends:
        S, g = snaps[int(k)]
        Sinv, Pi, _, _, weak_cov = _gauge(S, result.theta_rad, result.scale, q, result.param_names, max_sigma,
                                          prior_note)
        step = (Pi @ (Sinv @ g)).reshape(N, q)
        th.append(result.theta_rad + step[:, 0])
        sc.append(result.scale + step[:, 1:] if q == 3 else result.scale.copy())
        sg.append(np.sqrt(np.clip(np.diag(Pi @ Sinv @ Pi.T + weak_cov), 0.0, None)))
    return np.array(th), np.array(sg), np.array(sc)
