"""The regulation examples (Vamvoudakis & Lewis 2010: the nonlinear plant of §6.2 and the
linear F-16 of §6.1) written as a researcher would without this framework: NumPy, the
degree-2 monomials by hand, SciPy's ``solve_ivp`` (RK45). A baseline of
``benchmarks/run.py``; it shares no code with ``mwmr_torch`` beyond reading the same config.

Same equations and state layout as :class:`mwmr_torch.learning.learner.OnlineActorCritic`
for a regulation task: y = [x (n) | Ŵc (N) | Ŵa (N) | Γ (N²) | J (1)].
Supported: ``vl2010`` and ``linear`` plants, polynomial basis of degree 2 over x, critic
(29), actor (34), paper or sines probing on one input, λ_M none, no discount.

    python benchmarks/numpy_regulation.py CONFIGS.json OUT.json   # resolved configs, as benchmarks/run.py writes them
"""
from __future__ import annotations

import itertools
import math
import sys

import numpy as np
from scipy.integrate import solve_ivp

from mwmr_torch.engine.problem import effective  # noqa: E402


class RegulationProblem:
    """The right-hand side of the learning loop of a regulation config.

    Args:
        cfg: a resolved mwmr_torch config (dict) of the supported kind.
    """

    def __init__(self, cfg: dict):
        cfg = effective(cfg)  # every component parameter the run uses, defaults included
        p, c, a, pr = cfg["plant"], cfg["critic"], cfg["actor"], cfg["probing"]
        if cfg["task"]["kind"] != "regulation" or p["kind"] not in ("vl2010", "linear"):
            raise ValueError("this baseline implements regulation of the vl2010 and linear plants only")
        if cfg["basis"]["kind"] != "polynomial" or cfg["basis"]["degrees"] != [2] or cfg["basis"]["coords"] is not None:
            raise ValueError("this baseline implements the degree-2 polynomial basis over x only")
        if c["law"] != "normalized_ls" or a["law"] != "modified" or cfg["cost"]["lambda_m"]["kind"] != "none":
            raise ValueError("this baseline implements laws (29), (34) and lambda_m: none only")
        if pr["kind"] not in ("paper", "sines", "none") or cfg["cost"]["discount"]:
            raise ValueError("this baseline implements paper, sines or no probing, undiscounted")
        if p["kind"] == "linear":
            self.A = np.asarray(p["A"], float)
            self.B = np.asarray(p["B"], float).reshape(len(self.A), -1)
        n = 2 if p["kind"] == "vl2010" else len(self.A)
        self.kind, self.n = p["kind"], n
        pairs = list(itertools.combinations_with_replacement(range(n), 2))   # x_i x_j, i ≤ j
        self.I = np.array([i for i, _ in pairs])
        self.J = np.array([j for _, j in pairs])
        self.N = N = len(pairs)
        Q = cfg["cost"]["Q"]
        self.Q = np.eye(n) * Q if np.ndim(Q) == 0 else np.asarray(Q, float)
        self.R = float(np.asarray(cfg["cost"]["R"]).reshape(-1)[0])
        self.eta_c, self.beta, self.nu = c["eta_c"], c["beta"], c["nu"]
        self.eta_a1, self.eta_a2, self.eta_a = a["eta_a1"], a["eta_a2"], a["eta_a"]
        self.probe = pr["kind"]
        self.scale, self.until = pr.get("scale", 0.0), pr.get("until", math.inf)
        if self.probe == "sines":
            self.amp, self.freq = np.asarray(pr["amplitudes"], float), np.asarray(pr["frequencies"], float)
            self.phase = np.zeros_like(self.freq) if pr["phases"] is None else np.asarray(pr["phases"], float)
        self.n_fev = 0
        x0 = np.asarray(p["x0"], float)
        G0 = np.eye(N) * c["Gamma0"]
        self.y0 = np.concatenate((x0, np.full(N, float(c["W0"])), np.full(N, float(a["W0"])), G0.ravel(), [0.0]))

    def plant(self, x):
        """f(x) (n,) and g(x) (n,)."""
        if self.kind == "linear":
            return self.A @ x, self.B[:, 0]
        c = math.cos(2 * x[0]) + 2
        return np.array([-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c * c)]), np.array([0.0, c])

    def noise(self, t):
        if self.probe == "none" or t >= self.until:
            return 0.0
        if self.probe == "sines":
            return self.scale * float(self.amp @ np.sin(self.freq * t + self.phase))
        s = math.sin
        return self.scale * (s(t) ** 2 * math.cos(t) + s(2 * t) ** 2 * math.cos(0.1 * t) + s(-1.2 * t) ** 2 * math.cos(0.5 * t)
                             + s(t) ** 5 + s(1.2 * t) ** 2 + math.cos(2.4 * t) * s(2.4 * t) ** 3)

    def __call__(self, t, y):
        self.n_fev += 1
        n, N = self.n, self.N
        x, Wc, Wa = y[:n], y[n:n + N], y[n + N:n + 2 * N]
        Gamma = y[n + 2 * N:n + 2 * N + N * N].reshape(N, N)
        dphi = np.zeros((N, n))                           # ∂(x_i x_j)/∂x
        k = np.arange(N)
        dphi[k, self.I] += x[self.J]
        dphi[k, self.J] += x[self.I]
        f, g = self.plant(x)
        dphi_g = dphi @ g
        u_hat = -0.5 / self.R * (dphi_g @ Wa)            # (26)
        sigma = dphi @ f + dphi_g * u_hat
        r = x @ self.Q @ x
        delta = r + self.R * u_hat ** 2 + sigma @ Wc      # (28)
        Gs = Gamma @ sigma
        m2 = 1 + self.nu * sigma @ Gs
        dWc = -self.eta_c * Gs * delta / m2               # (29)
        dGamma = -self.eta_c * (np.outer(Gs, Gs) / m2 - self.beta * Gamma)
        D1Wa = -2 * dphi_g * u_hat
        dWa = -self.eta_a1 * (Wa - Wc) - self.eta_a2 * Wa + self.eta_a / 4 * D1Wa * (sigma @ Wc / m2)   # (34)
        u = u_hat + self.noise(t)
        return np.concatenate((f + g * u, dWc, dWa, dGamma.ravel(), [r + self.R * u ** 2]))


def simulate(cfg: dict, t_eval: np.ndarray, method: str = "RK45"):
    """Integrate with ``solve_ivp`` at the config's tolerances; returns (result, problem).

    Args:
        cfg: resolved config.
        t_eval: sample times.
        method: solve_ivp method.
    """
    prob = RegulationProblem(cfg)
    s = cfg["solver"]
    sol = solve_ivp(prob, (0.0, float(t_eval[-1])), prob.y0, method=method, t_eval=t_eval, rtol=s["rtol"], atol=s["atol"])
    return sol, prob


if __name__ == "__main__":
    from numpy_baseline import run_configs  # the same command line as the paper's baseline

    sys.exit(run_configs(sys.argv[1:], simulate))
