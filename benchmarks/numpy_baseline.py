"""The paper's closed loop written the way a researcher would without this framework:
NumPy arrays, hand-written ∇φ, SciPy's ``solve_ivp`` (RK45 = Dormand–Prince 5(4), as
MATLAB's ode45). It is the baseline of ``benchmarks/run.py`` and shares no code with
``mwmr_torch`` beyond reading the same config dict.

Same equations and state layout as :class:`mwmr_torch.learning.learner.OnlineActorCritic`:
y = [x (6) | x_r (6) | Ŵc (N) | Ŵa (N) | Γ (N²) | J (1)].
Supported: mecanum3 plant, harmonic tracking, polynomial/paper51 basis, critic (29),
actor (34), paper or no probing with ``channels: same``.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from mwmr_torch.engine.problem import effective  # noqa: E402

TABLE_I = {"m": 10.0, "l": 0.5, "r": 0.05, "I_theta": 5.0, "I_phi": 0.1, "mu": 1.0}


def body_matrices(params: dict) -> tuple[np.ndarray, np.ndarray]:
    """The robot's friction and input matrices in the body frame, μA⁻¹M⁻¹A and rA⁻¹M⁻¹ (8),
    from Table I updated by ``params``."""
    p = dict(TABLE_I, **params)
    alpha = np.array([(2 * i - 1) * math.pi / 3 for i in (1, 2, 3)])
    A = np.stack((np.sin(alpha), -np.cos(alpha), np.full(3, -p["l"])), -1)
    m, l, r = p["m"], p["l"], p["r"]
    m1 = 4 * m * r**2 / 9 + p["I_theta"] * r**2 / (9 * l**2) + p["I_phi"]
    m2 = p["I_theta"] * r**2 / (9 * l**2) - 2 * m * r**2 / 9
    M = np.full((3, 3), m2) + (m1 - m2) * np.eye(3)
    A_inv, M_inv = np.linalg.inv(A), np.linalg.inv(M)
    return p["mu"] * A_inv @ M_inv @ A, r * A_inv @ M_inv


def unpack(y: np.ndarray, N: int) -> tuple:
    """x, x_r, Ŵc, Ŵa, Γ (N × N) of the joint state [x (6) | x_r (6) | Ŵc | Ŵa | Γ | J]."""
    return y[:6], y[6:12], y[12:12 + N], y[12 + N:12 + 2 * N], y[12 + 2 * N:12 + 2 * N + N * N].reshape(N, N)


def paper51_exponents() -> np.ndarray:
    """Exponent rows of the 51-term basis (ERRATA.md order), ``(51, 12)``."""
    def term(*pairs):
        row = [0] * 12
        for j, k in pairs:
            row[j - 1] += k
        return row
    rows = [term((i, 2)) for i in (1, 2, 3)]
    rows += [term((i, 1), (j, 1)) for i in (1, 2, 3) for j in (4, 5, 6)]
    rows += [term((1, 2), (2, 2)), term((1, 2), (3, 2)), term((2, 2), (3, 2))]
    rows += [term((i, 2), (j, 2)) for i in range(1, 7) for j in range(7, 13)]
    return np.array(rows)


class PaperProblem:
    """The right-hand side of the paper's learning loop for one config.

    Args:
        cfg: a resolved mwmr_torch config (dict) of the supported kind.
    """

    def __init__(self, cfg: dict):
        cfg = effective(cfg)  # every component parameter the run uses, defaults included
        if cfg["plant"]["kind"] != "mecanum3" or cfg["task"]["kind"] != "tracking":
            raise ValueError("the NumPy baseline implements the Mecanum tracking task only")
        if cfg["critic"]["law"] != "normalized_ls" or cfg["actor"]["law"] != "modified":
            raise ValueError("the NumPy baseline implements laws (29) and (34) only")
        if cfg["probing"]["kind"] not in ("paper", "none") or cfg["probing"].get("channels", "same") != "same":
            raise ValueError("the NumPy baseline implements the paper's probing (channels: same) only")
        if cfg["cost"]["lambda_m"]["kind"] != "none":
            raise ValueError("the NumPy baseline implements lambda_m: none only")
        self.friction_body, self.input_body = body_matrices(cfg["plant"])
        self.slip = float(cfg["plant"]["slip"])
        ref = cfg["task"]["reference"]
        self.omega2 = np.asarray(ref["omega"], float) ** 2
        b = cfg["basis"]
        if b["kind"] == "paper51":
            self.E, self.c = paper51_exponents(), np.full(51, 0.5)
        elif b["kind"] == "polynomial" and b["exponents"] is not None:
            self.E = np.asarray(b["exponents"])
            c = b["coefficients"] if b["coefficients"] is not None else b["coefficient"]
            self.c = np.broadcast_to(np.asarray(c, float), (len(self.E),)).copy()
        else:
            raise ValueError("the NumPy baseline needs basis kind paper51 or explicit polynomial exponents")
        self.N = N = len(self.E)
        self.n = 6  # plant states
        self.Em1 = np.maximum(self.E - 1, 0)
        Q, R = cfg["cost"]["Q"], cfg["cost"]["R"]
        self.Q = np.eye(6) * Q if np.ndim(Q) == 0 else (np.diag(Q) if np.ndim(Q) == 1 else np.asarray(Q))
        self.R = np.eye(3) * R if np.ndim(R) == 0 else (np.diag(R) if np.ndim(R) == 1 else np.asarray(R))
        self.R_inv = np.linalg.inv(self.R)
        self.gamma = float(cfg["cost"]["discount"])
        c, a = cfg["critic"], cfg["actor"]
        self.eta_c, self.beta, self.nu = c["eta_c"], c["beta"], c["nu"]
        self.eta_a1, self.eta_a2, self.eta_a = a["eta_a1"], a["eta_a2"], a["eta_a"]
        pr = cfg["probing"]
        self.probe_scale = 0.0 if pr["kind"] == "none" else pr["scale"]
        self.until = pr.get("until", math.inf)
        self.n_fev = 0
        # initial state
        x0 = cfg["plant"]["x0"]
        amp, om, ph = (np.asarray(ref[k], float) for k in ("amplitude", "omega", "phase"))
        xr0 = np.concatenate((amp * np.cos(ph), -amp * om * np.sin(ph)))
        x0 = xr0.copy() if x0 is None else np.asarray(x0, float)
        Wc0 = np.broadcast_to(np.asarray(c["W0"], float), (N,))
        Wa0 = np.broadcast_to(np.asarray(a["W0"], float), (N,))
        G0 = c["Gamma0"]
        Gamma0 = np.eye(N) * G0 if np.ndim(G0) == 0 else (np.diag(G0) if np.ndim(G0) == 1 else np.asarray(G0))
        self.y0 = np.concatenate((x0, xr0, Wc0, Wa0, Gamma0.ravel(), [0.0]))

    def phi_dphi(self, z):
        """φ(z) (N,) and ∇φ(z) (N, 12), by hand: ∂_j ∏ z_i^E_i = E_j z_j^(E_j−1) ∏_{i≠j} z_i^E_i."""
        P = z ** self.E                                   # (N, 12)
        dP = self.E * z ** self.Em1
        ones = np.ones((self.N, 1))
        left = np.cumprod(np.hstack((ones, P[:, :-1])), 1)
        right = np.cumprod(np.hstack((ones, P[:, :0:-1])), 1)[:, ::-1]
        phi = self.c * P.prod(1)
        return phi, self.c[:, None] * dP * left * right

    def __call__(self, t, y):
        self.n_fev += 1
        x, xr, Wc, Wa, Gamma = unpack(y, self.N)
        e = x - xr
        z = np.concatenate((e, xr))
        hr = np.concatenate((xr[3:], -self.omega2 * xr[:3]))

        def f_g(s):  # nominal f̄ v and ḡ (8) at state s
            c, sn = math.cos(s[2]), math.sin(s[2])
            Rm = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
            v = s[3:]
            fric = Rm @ (self.friction_body @ (Rm.T @ v))
            fv = np.array([-v[2] * v[1], v[2] * v[0], 0.0]) - fric
            return fv, Rm @ self.input_body

        fv_r, g_r = f_g(xr)
        tau_r = np.linalg.solve(g_r, hr[3:] - fv_r)       # (11): ḡ is square and invertible
        fv, g = f_g(x)
        F = np.concatenate((x[3:] - hr[:3], fv + g @ tau_r - hr[3:], hr))     # (12)
        phi, dphi = self.phi_dphi(z)
        dphi_G = dphi[:, 3:6] @ g                          # G = (0; ḡ; 0)
        u_hat = -0.5 * self.R_inv @ (dphi_G.T @ Wa)       # (26)
        sigma = dphi @ F + dphi_G @ u_hat - self.gamma * phi
        r = e @ self.Q @ e
        delta = r + u_hat @ self.R @ u_hat + sigma @ Wc  # (28)
        Gs = Gamma @ sigma
        m2 = 1 + self.nu * sigma @ Gs
        dWc = -self.eta_c * Gs * delta / m2               # (29)
        dGamma = -self.eta_c * (np.outer(Gs, Gs) / m2 - self.beta * Gamma)
        D1Wa = -2 * dphi_G @ u_hat
        dWa = -self.eta_a1 * (Wa - Wc) - self.eta_a2 * Wa + self.eta_a / 4 * D1Wa * (sigma @ Wc / m2)   # (34)
        if t < self.until and self.probe_scale:
            s = math.sin
            n = (s(t) ** 2 * math.cos(t) + s(2 * t) ** 2 * math.cos(0.1 * t) + s(-1.2 * t) ** 2 * math.cos(0.5 * t)
                 + s(t) ** 5 + s(1.2 * t) ** 2 + math.cos(2.4 * t) * s(2.4 * t) ** 3)
            u = u_hat + self.probe_scale * n
        else:
            u = u_hat
        tau = u + tau_r
        acc = (1 - self.slip) * (fv + g @ tau)            # (8) with slip
        dJ = r + u @ self.R @ u
        return np.concatenate((x[3:], acc, hr, dWc, dWa, dGamma.ravel(), [dJ]))


def simulate(cfg: dict, t_eval: np.ndarray, rtol: float | None = None, atol: float | None = None,
             method: str = "RK45"):
    """Integrate with ``solve_ivp``; returns (scipy result, the problem with its nfev count).

    Args:
        cfg: resolved config.
        t_eval: sample times.
        rtol: relative tolerance (the config's when None).
        atol: absolute tolerance (the config's when None).
        method: solve_ivp method.
    """
    prob = PaperProblem(cfg)
    rtol = cfg["solver"]["rtol"] if rtol is None else rtol
    atol = cfg["solver"]["atol"] if atol is None else atol
    sol = solve_ivp(prob, (0.0, float(t_eval[-1])), prob.y0, method=method, t_eval=t_eval, rtol=rtol, atol=atol)
    return sol, prob


def run_configs(argv: list[str], simulate) -> int:
    """``SCRIPT CONFIGS.json OUT.json``: run every resolved config of the list one after
    another with ``simulate(cfg, t_eval)`` (a fresh process without torch, as a researcher's
    script) and write ``{"nfev": [...], "status": [...], "seconds": [...] (each solve alone),
    "x": the first one's plant states (the problem's first ``n`` columns) at the logging times}``.

    Args:
        argv: the two paths.
        simulate: ``simulate(cfg, t_eval) -> (solve_ivp result, problem)``.
    """
    import json

    cfgs = json.loads(open(argv[0]).read())
    import time

    out = {"nfev": [], "status": [], "x": None, "seconds": []}
    for cfg in cfgs:
        every = cfg["logging"]["every"]
        t = np.arange(0.0, cfg["duration"] + 1e-9 * every, every)
        t0 = time.perf_counter()
        sol, prob = simulate(cfg, t)
        out["seconds"].append(time.perf_counter() - t0)  # the solve alone: set-up and solve_ivp
        out["nfev"].append(int(sol.nfev))
        out["status"].append("completed" if sol.success else sol.message)
        if out["x"] is None:
            out["x"] = sol.y[:prob.n].T.tolist()
    with open(argv[1], "w") as fh:
        json.dump(out, fh)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(run_configs(sys.argv[1:], simulate))
