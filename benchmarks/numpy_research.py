"""The research configs (optimal_q1, optimal_q1_deep) written the way a researcher would
without this framework: NumPy arrays, hand-written ∇φ, SciPy's ``solve_ivp`` (RK45, the same
Dormand–Prince pair as our dopri5). The baseline of ``benchmarks/run.py``'s research rows; it
shares no code with ``mwmr_torch`` and imports no torch.

Same equations and state layout as :class:`mwmr_torch.learning.learner.OnlineActorCritic`:
y = [x (6) | x_r (6) | Ŵc (N) | Ŵa (N) | Γ (N²) | J (1)], the critic learning from Bellman-error
extrapolation at K points (the points' terms of (29)/(34) as the learner adds them, with the
points' own forgetting β₂), the actor (34). The points are redrawn at every logging time, so
the run is integrated one logging interval at a time (the right-hand side changes between
them). What the config leaves to a random draw — the points of every interval, the reference
states of the orbit sampler, the deep basis' random network — comes from the driver in an
``.npz`` (``cfg["_data"]``): data, not code.

    python numpy_research.py CONFIGS.json OUT.json
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np
from numpy_baseline import body_matrices, unpack
from scipy.integrate import solve_ivp

from mwmr_torch.engine.problem import effective  # noqa: E402


class ResearchProblem:
    """The learning loop of a research config, vectorized over the trajectory's point and the
    K extrapolation points.

    Args:
        cfg: a resolved mwmr_torch config (dict) with ``_data``, the driver's ``.npz``.
    """

    def __init__(self, cfg: dict):
        cfg = effective(cfg)  # every component parameter the run uses, defaults included
        if cfg["plant"]["kind"] != "mecanum3" or cfg["task"]["kind"] != "tracking":
            raise ValueError("the research baseline implements the Mecanum tracking task only")
        if cfg["critic"]["law"] != "normalized_ls" or cfg["actor"]["law"] != "modified":
            raise ValueError("the research baseline implements laws (29) and (34) only")
        if cfg["probing"]["kind"] != "none" or cfg["cost"]["lambda_m"]["kind"] != "none":
            raise ValueError("the research baseline implements no probing and lambda_m: none only")
        data = np.load(cfg["_data"])
        self.friction_body, self.input_body = body_matrices(cfg["plant"])
        self.slip = float(cfg["plant"]["slip"])
        ref = cfg["task"]["reference"]
        self.omega2 = np.asarray(ref["omega"], float) ** 2
        if "exponents" in data:                        # a polynomial basis
            E, self.c = data["exponents"], data["coefficients"]
            N, a = len(E), max(1, int((E > 0).sum(1).max()))
            # each term's few factors z_j^e, as indices into a power table [z⁰ | z¹ | … | z^D]
            self.degree, slot, power = int(E.max()), np.zeros((N, a), int), np.zeros((N, a))
            onehot = np.zeros((N, a, E.shape[1]))
            for n in range(N):  # once
                cols = np.nonzero(E[n])[0]
                slot[n, :len(cols)], power[n, :len(cols)] = E[n, cols] * E.shape[1] + cols, E[n, cols]
                onehot[n, np.arange(len(cols)), cols] = 1.0
            self.slot, self.power, self.onehot = slot, power, onehot
            self.lower = np.maximum(slot - E.shape[1], 0)
            self.phi_dphi = self.polynomial
        else:                                          # the quadratic-MLP basis: (1, x_r, h(x_r)) ⊗ e_i e_j
            self.layers = [(data[f"W{k}"], data[f"b{k}"]) for k in range(int(data["layers"]))]
            self.linear = bool(data["linear"])
            self.I, self.J = np.triu_indices(6)
            self.phi_dphi = self.quadratic_mlp
            N = len(self.I) * (1 + (6 if self.linear else 0) + len(self.layers[-1][1]))
        self.N = N
        Q, R = cfg["cost"]["Q"], cfg["cost"]["R"]
        self.Q = np.eye(6) * Q if np.ndim(Q) == 0 else np.asarray(Q, float) * np.eye(6)
        self.R = np.eye(3) * R if np.ndim(R) == 0 else np.asarray(R, float) * np.eye(3)
        self.R_inv = np.linalg.inv(self.R)
        self.gamma = float(cfg["cost"]["discount"])
        c, a, x = cfg["critic"], cfg["actor"], cfg["critic"]["extrapolation"]
        self.eta_c, self.beta, self.nu = c["eta_c"], c["beta"], c["nu"]
        self.eta_a1, self.eta_a2, self.eta_a = a["eta_a1"], a["eta_a2"], a["eta_a"]
        self.eta_c2, self.forgetting = x["eta_c2"], x["forgetting"]
        self.half_widths, self.units, self.rows = data["half_widths"], data["units"], data["rows"]
        self.orbit = data["orbit"] if "orbit" in data else None
        self.n, self.n_fev = 6, 0
        self.draw(0)
        amp, om, ph = (np.asarray(ref[k], float) for k in ("amplitude", "omega", "phase"))
        xr0 = np.concatenate((amp * np.cos(ph), -amp * om * np.sin(ph)))
        x0 = xr0.copy() if cfg["plant"]["x0"] is None else np.asarray(cfg["plant"]["x0"], float)
        G0 = c["Gamma0"]
        Gamma0 = np.eye(N) * G0 if np.ndim(G0) == 0 else np.asarray(G0, float)
        self.y0 = np.concatenate((x0, xr0, data["Wc0"], data["Wa0"], Gamma0.ravel(), [0.0]))

    def draw(self, index: int) -> None:
        """The extrapolation points of logging interval ``index``: e_k = unit·b, x_r from the orbit."""
        self.offsets = self.units[index] * self.half_widths           # (K, 6)
        self.orbit_xr = self.orbit[self.rows[index]] if self.orbit is not None else None

    def polynomial(self, z):
        """φ (M, N) and ∇φ (M, N, 12) of c·∏ z_j^E_j, by hand from each term's factor slots:
        ∂/∂z_j of the slot z_j^e is e z_j^(e−1) times the term's other factors."""
        table = np.concatenate([np.ones_like(z)] + [z ** k for k in range(1, self.degree + 1)], -1)
        f, low = table[:, self.slot], table[:, self.lower]            # (M, N, a)
        a = f.shape[-1]
        ones = np.ones(f.shape[:2] + (1,))
        left = np.cumprod(np.concatenate((ones, f[..., :-1]), -1), -1)
        right = np.cumprod(np.concatenate((ones, f[..., :0:-1]), -1), -1)[..., ::-1] if a > 1 else ones
        slot_d = self.c[:, None] * self.power * low * left * right
        return self.c * f.prod(-1), (slot_d[:, :, None, :] @ self.onehot)[:, :, 0]

    def quadratic_mlp(self, z):
        """φ and ∇φ of (1, [x_r,] h(x_r)) ⊗ (e_i e_j)_{i≤j}, h a tanh MLP, by hand."""
        e, xr = z[:, :6], z[:, 6:]
        h, dh = xr, np.broadcast_to(np.eye(6), (len(z), 6, 6))
        for k, (W, b) in enumerate(self.layers):
            h, dh = h @ W.T + b, W @ dh
            if k < len(self.layers) - 1:
                h = np.tanh(h)
                dh = (1 - h * h)[..., None] * dh
        M = len(z)
        ext = np.concatenate([np.ones((M, 1))] + ([xr] if self.linear else []) + [h], -1)          # (M, F1)
        dext = np.concatenate([np.zeros((M, 1, 6))] + ([np.broadcast_to(np.eye(6), (M, 6, 6))] if self.linear else [])
                              + [dh], 1)                                                          # (M, F1, 6)
        quad = e[:, self.I] * e[:, self.J]                                                         # (M, P)
        eye = np.eye(6)
        dquad = e[:, self.I, None] * eye[self.J] + e[:, self.J, None] * eye[self.I]                 # (M, P, 6)
        phi = (ext[:, :, None] * quad[:, None, :]).reshape(M, -1)
        d_e = ext[:, :, None, None] * dquad[:, None]                                               # (M, F1, P, 6)
        d_r = dext[:, :, None, :] * quad[:, None, :, None]
        return phi, np.concatenate((d_e, d_r), -1).reshape(M, self.N, 12)

    def f_g(self, s):
        """f̄ v and ḡ (8) at the plant states s (M, 6): ((M, 3), (M, 3, 3))."""
        c, sn = np.cos(s[:, 2]), np.sin(s[:, 2])
        Rm = np.zeros((len(s), 3, 3))
        Rm[:, 0, 0], Rm[:, 0, 1], Rm[:, 1, 0], Rm[:, 1, 1], Rm[:, 2, 2] = c, -sn, sn, c, 1.0
        v = s[:, 3:]
        body = (v[:, None, :] @ Rm)[:, 0]                             # Rᵀv
        fric = (Rm @ (body @ self.friction_body.T)[..., None])[..., 0]
        fv = np.stack((-v[:, 2] * v[:, 1], v[:, 2] * v[:, 0], np.zeros(len(s))), -1) - fric
        return fv, Rm @ self.input_body

    def model(self, z):
        """F (12), G (12 × 3) of (12)–(13) and τ_r (11) at the points z (M, 12)."""
        e, xr = z[:, :6], z[:, 6:]
        x = e + xr
        hr = np.concatenate((xr[:, 3:], -self.omega2 * xr[:, :3]), -1)
        fv_r, g_r = self.f_g(xr)
        tau_r = np.linalg.solve(g_r, (hr[:, 3:] - fv_r)[..., None])[..., 0]
        fv, g = self.f_g(x)
        F = np.concatenate((x[:, 3:] - hr[:, :3], fv + (g @ tau_r[..., None])[..., 0] - hr[:, 3:], hr), -1)
        G = np.zeros((len(z), 12, 3))
        G[:, 3:6] = g
        return F, G, tau_r, fv, g

    def __call__(self, t, y):
        self.n_fev += 1
        x, xr, Wc, Wa, Gamma = unpack(y, self.N)
        z = np.concatenate((x - xr, xr))
        rest = self.orbit_xr if self.orbit_xr is not None else np.broadcast_to(xr, self.offsets.shape)
        Z = np.concatenate((z[None], np.concatenate((self.offsets, rest), -1)))     # the trajectory, then K points
        F, G, tau_r, fv, g = self.model(Z)
        phi, dphi = self.phi_dphi(Z)
        dG = dphi @ G                                                               # (M, N, 3)
        u = -0.5 * (Wa @ dG) @ self.R_inv.T                                        # (26)
        S = (dphi @ F[..., None])[..., 0] + (dG @ u[..., None])[..., 0] - self.gamma * phi
        e = Z[:, :6]
        r = ((e @ self.Q) * e).sum(1)
        delta = r + ((u @ self.R) * u).sum(1) + S @ Wc                              # (28)
        D1 = -2 * (dG @ u[..., None])[..., 0]
        GS = S @ Gamma.T                                                            # Γσ of every point: one GEMM
        m2 = 1 + self.nu * (S * GS).sum(1)
        K = len(Z) - 1
        dWc = -self.eta_c * GS[0] * delta[0] / m2[0]                                # (29)
        dGamma = -self.eta_c * (np.outer(GS[0], GS[0]) / m2[0] - self.beta * Gamma)
        sw = S[0] @ Wc / m2[0]
        dWa = -self.eta_a1 * (Wa - Wc) - self.eta_a2 * Wa + self.eta_a / 4 * D1[0] * sw   # (34)
        w = 1 / m2[1:]
        dWc = dWc + self.eta_c2 * -(GS[1:] * (delta[1:] * w)[:, None]).mean(0)      # the points' terms [24]
        dGamma = dGamma + self.eta_c2 * (-(GS[1:] * w[:, None]).T @ GS[1:] / K + self.forgetting * Gamma)
        dWa = dWa + self.eta_c2 * self.eta_a / 4 * (D1[1:] * ((S[1:] @ Wc) * w)[:, None]).mean(0)
        tau = u[0] + tau_r[0]
        acc = (1 - self.slip) * (fv[0] + g[0] @ tau)                                # (8) with slip
        hr = F[0, 6:]
        dJ = r[0] + u[0] @ self.R @ u[0]
        return np.concatenate((x[3:], acc, hr, dWc, dWa, dGamma.ravel(), [dJ]))


def simulate(cfg: dict, t_eval: np.ndarray):
    """Integrate one logging interval at a time (the points are redrawn at each logging time),
    carrying the state. Returns (a result with ``nfev``, ``success``, ``message``, ``y`` at the
    logging times and ``Wc`` at the end, the problem)."""
    prob = ResearchProblem(cfg)
    rtol, atol = cfg["solver"]["rtol"], cfg["solver"]["atol"]
    y, ys, ok, msg = prob.y0, [prob.y0[:12]], True, "completed"
    for k in range(len(t_eval) - 1):
        prob.draw(k)
        sol = solve_ivp(prob, (float(t_eval[k]), float(t_eval[k + 1])), y, method="RK45", rtol=rtol, atol=atol)
        if not sol.success:
            ok, msg = False, sol.message
            break
        y = sol.y[:, -1]
        ys.append(y[:12])
    N = prob.N

    class Result:
        pass

    res = Result()
    res.nfev, res.success, res.message = prob.n_fev, ok, msg
    res.y, res.Wc = np.array(ys).T, y[12:12 + N]
    return res, prob


def main(argv: list[str]) -> int:
    """``CONFIGS.json OUT.json``: every config in turn; writes ``nfev``, ``status``, the first
    one's plant states ``x`` at the logging times, its final ``Wc`` and the seconds inside."""
    cfgs = json.loads(open(argv[0]).read())
    out = {"nfev": [], "status": [], "x": None, "Wc": None, "seconds": []}
    for cfg in cfgs:
        every = cfg["logging"]["every"]
        t = np.arange(0.0, cfg["duration"] + 1e-9 * every, every)
        t0 = time.perf_counter()
        res, prob = simulate(cfg, t)
        out["seconds"].append(time.perf_counter() - t0)
        out["nfev"].append(int(res.nfev))
        out["status"].append("completed" if res.success else res.message)
        if out["x"] is None:
            out["x"], out["Wc"] = res.y[:prob.n].T.tolist(), res.Wc.tolist()
    with open(argv[1], "w") as fh:
        json.dump(out, fh)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
