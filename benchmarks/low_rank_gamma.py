"""Benchmark: would Γ's Runge–Kutta stages in low-rank form pay? (issue 23, item 2)

    python benchmarks/low_rank_gamma.py              # N = 51, P = 1 (repro) and N = 147, P = 31 (optimal_q1)
    python benchmarks/low_rank_gamma.py --sizes 51:1

For the critic law (29) Γ̇ = aΓ + Uᵀdiag(d)U (a = ηcβ, U = Γσ_k, one row per point), so every
stage of a dopri5 step has Γ_i = α_iΓ₀ + Σ_{m<i} U_mᵀdiag(c_im d_m)U_m exactly: a stage needs
Γ₀S and small products instead of forming Γ_i, and only the step's end and its error are
N × N. This script times one trial step both ways, each compiled with ``torch.compile``
(C++ wrapper, one thread; the compiled loop's settings), on a stand-in right-hand side of the
same shapes (130 other state entries, σ from 12 of them at P points, N terms) for batches of 1, 4 and 64 rows, and
prints the dense / low-rank ratio with the agreement of the two steps. It is a probe of the
arithmetic, not the engine: the engine's steps are not changed by it.
"""
from __future__ import annotations

import argparse
import time

import torch

from mwmr_torch.solvers.dopri5 import _A, _C, _E

N_OTHER = 130
N_Z = 12


def stand_in(N: int, P: int):
    """A right-hand side of the law's shape: dense ``f(t, y)`` and low-rank ``g(t, x, apply)``
    (``apply(S)`` = SΓᵀ; returns the other rates and (a, U, d) of Γ̇)."""
    W = torch.randn(P, N_Z, N, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 0.3

    def sigma(x):                                                  # (B, P, N) from the 12 learner states
        return torch.tanh(torch.einsum("bn,pnm->bpm", x[:, :N_Z], W))

    def others(x, Gs, m2):
        return -x + 1e-3 * Gs[:, 0, :N_OTHER].sum(-1, keepdim=True) / m2[:, :1]

    def f(t, y):
        B = y.shape[0]
        x, G = y[:, :N_OTHER], y[:, N_OTHER:].reshape(B, N, N)
        s = sigma(x)
        Gs = s @ G.transpose(-1, -2)
        m2 = 1 + (s * Gs).sum(-1)
        dG = 0.006 * G - (Gs / m2.unsqueeze(-1)).transpose(1, 2) @ Gs          # (29)'s Γ̇ with K points
        return torch.cat((others(x, Gs, m2), dG.reshape(B, -1)), -1)

    def g(t, x, apply):
        s = sigma(x)
        Gs = apply(s)
        m2 = 1 + (s * Gs).sum(-1)
        return others(x, Gs, m2), torch.full_like(m2[:, 0], 0.006), Gs, -1 / m2
    return f, g


def norms(err, y0, y1):
    return (err / (1e-8 + 1e-6 * torch.maximum(y0.abs(), y1.abs()))).pow(2).mean(-1).sqrt()


def dense_step(f):
    def attempt(t, h, y, k1):
        ks = [k1]
        for i in range(1, 7):
            yi = y + h * sum(a * k for a, k in zip(_A[i], ks) if a)
            ks.append(f(t + _C[i] * h, yi))
        return yi, ks[6], norms(h * sum(e * k for e, k in zip(_E, ks) if e), y, yi)
    return attempt


def low_rank_step(g, N: int):
    """The same step with Γ_i = α_iΓ₀ + Σ_m U_mᵀdiag(c_im d_m)U_m (α, c per row)."""
    def weights(coef, Us, ds):  # Σ_m c_m U_mᵀdiag(d_m)U_m as one U and one (B, R) diagonal
        return torch.cat(Us, 1), torch.cat([w.unsqueeze(-1) * d for w, d in zip(coef, ds)], 1)

    def attempt(t, h, y, k1):
        B = y.shape[0]
        x0, G0 = y[:, :N_OTHER], y[:, N_OTHER:].reshape(B, N, N)
        rs, a, Us, ds = [k1[0]], [k1[1]], [k1[2]], [k1[3]]
        alpha, c = [torch.ones_like(k1[1])], [[]]
        for i in range(1, 8):
            row = _A[i] if i < 7 else _E
            al = (1 if i < 7 else 0) + h * sum(w * a[k] * alpha[k] for k, w in enumerate(row) if w)
            ci = [h * row[m] + h * sum(row[k] * a[k] * c[k][m] for k in range(m + 1, len(row)) if row[k])
                  for m in range(len(row))]
            if i == 7:  # the error: Σ e_k K_k in the same form
                U, d = weights(ci, Us, ds)
                Ge = al.reshape(-1, 1, 1) * G0 + (U.transpose(1, 2) * d.unsqueeze(1)) @ U
                err = torch.cat((h * sum(e * r for e, r in zip(_E, rs) if e), Ge.reshape(B, -1)), -1)
                return y_new, (rs[6], a[6], Us[6], ds[6]), norms(err, y, y_new)
            U, d = weights(ci, Us, ds)
            xi = x0 + h * sum(w * r for w, r in zip(row, rs) if w)

            def apply(s, al=al, U=U, d=d):
                return al.reshape(-1, 1, 1) * (s @ G0.transpose(-1, -2)) + ((s @ U.transpose(1, 2)) * d.unsqueeze(1)) @ U
            r, ai, Ui, di = g(t + _C[i] * h, xi, apply)
            alpha.append(al), c.append(ci), rs.append(r), a.append(ai), Us.append(Ui), ds.append(di)
            if i == 6:  # the 5th-order solution is stage 7's point (FSAL)
                y_new = torch.cat((xi, (al.reshape(-1, 1, 1) * G0 + (U.transpose(1, 2) * d.unsqueeze(1)) @ U)
                                   .reshape(B, -1)), -1)
    return attempt


def per_call(fn, *args, reps: int = 100) -> float:
    """The fastest of five blocks of ``reps`` calls, µs per call (after a warm-up)."""
    for _ in range(30):
        fn(*args)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn(*args)
        best = min(best, (time.perf_counter() - t0) / reps * 1e6)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="51:1,147:31", help="N:P pairs (terms : points), comma-separated")
    ap.add_argument("--batches", default="1,4,64", help="row counts")
    args = ap.parse_args()
    opts = {"cpp_wrapper": True, "cpp.threads": 1}
    print(f"torch {torch.__version__}; one trial step of dopri5, compiled, µs per call")
    print("| N | P | rows | dense | low-rank | dense / low-rank | steps agree to | error norms agree to |")
    print("|---|---|---|---|---|---|---|---|")
    for pair in args.sizes.split(","):
        N, P = (int(v) for v in pair.split(":"))
        f, g = stand_in(N, P)
        for B in (int(b) for b in args.batches.split(",")):
            gen = torch.Generator().manual_seed(B)
            x = 0.3 * torch.randn(B, N_OTHER, generator=gen, dtype=torch.float64)
            A = 0.1 * torch.randn(B, N, N, generator=gen, dtype=torch.float64)
            G = 10 * torch.eye(N, dtype=torch.float64) + 0.01 * A @ A.transpose(1, 2)
            y = torch.cat((x, G.reshape(B, -1)), -1)
            t, h = torch.tensor(0.0, dtype=torch.float64), torch.tensor(0.01, dtype=torch.float64)
            k_dense = f(t, y)
            k_low = g(t, x, lambda s: s @ G.transpose(-1, -2))
            d_step, l_step = dense_step(f), low_rank_step(g, N)
            yd, _, nd = d_step(t, h, y, k_dense)
            yl, _, nl = l_step(t, h, y, k_low)
            agree = float((yd - yl).abs().max() / yd.abs().max())
            agree_n = float(((nd - nl).abs() / nd.abs()).max())
            cd = torch.compile(d_step, fullgraph=True, options=opts)
            cl = torch.compile(l_step, fullgraph=True, options=opts)
            td, tl = per_call(cd, t, h, y, k_dense), per_call(cl, t, h, y, k_low)
            print(f"| {N} | {P} | {B} | {td:.0f} | {tl:.0f} | {td / tl:.2f}× | {agree:.1e} | {agree_n:.1e} |", flush=True)


if __name__ == "__main__":
    main()
