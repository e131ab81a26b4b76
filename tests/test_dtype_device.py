"""The ``dtype`` and ``device`` keys: plant × basis × law built and evaluated in both dtypes;
a CUDA run where CUDA exists."""
import pytest
import torch
from conftest import CONFIGS

from mwmr_torch.core.config import ConfigError, load
from mwmr_torch.engine.problem import build

PROBLEMS = {
    "mecanum3 paper51": ("paper_rho_pos.yaml", []),
    "vl2010 polynomial": ("vl2010_nonlinear.yaml", []),
    "linear polynomial": ("vl2010_linear_f16.yaml", []),
    "vl2010 mlp": ("vl2010_nonlinear.yaml", ["basis.kind=mlp", "basis.degrees=null", "basis.size=6", "basis.widths=[8]"]),
    "mecanum3 extrapolated": ("repro_rho_pos.yaml", ["critic.extrapolation.points=3"]),
}
# the gradient law takes no β, ν and VL2010's actor no ηa2: those keys are nulled (the other law's parameters)
LAWS = {"(29)+(34)": [], "gradient+vl2010": ["critic.law=gradient", "critic.beta=null", "critic.nu=null",
                                              "actor.law=vl2010", "actor.eta_a2=null"]}


def rhs(config, sets, dtype):
    p = build(load(CONFIGS / config, sets + [f"dtype={dtype}"]))
    with torch.no_grad():
        return p.y0, p.learner(0.3, p.y0)


@pytest.mark.parametrize("laws", list(LAWS))
@pytest.mark.parametrize("problem", list(PROBLEMS))
def test_float32_problem_is_float32_throughout_and_matches_float64(problem, laws):
    config, sets = PROBLEMS[problem]
    sets = sets + LAWS[laws]
    y32, f32 = rhs(config, sets, "float32")
    y64, f64 = rhs(config, sets, "float64")
    assert y32.dtype == f32.dtype == torch.float32 and y64.dtype == f64.dtype == torch.float64
    scale = f64.abs().max()
    assert float((f32.double() - f64).abs().max() / scale) < 1e-4


def test_unknown_device_is_one_named_error():
    with pytest.raises(ConfigError, match="'device'"):
        load(CONFIGS / "vl2010_nonlinear.yaml", ["device=tpu9"])
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="no CUDA device"):
            load(CONFIGS / "vl2010_nonlinear.yaml", ["device=cuda"])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")
def test_cuda_run_matches_cpu():
    sets = ["duration=2"]
    out = {}
    for device in ("cpu", "cuda"):
        p = build(load(CONFIGS / "vl2010_nonlinear_extrapolation.yaml", sets + [f"device={device}"]))
        with torch.no_grad():
            st = p.solver.advance(p.learner, p.solver.init(p.learner, 0.0, p.y0), 2.0)
        assert st.y.device.type == device
        out[device] = st.y.cpu()
    assert torch.allclose(out["cpu"], out["cuda"], rtol=1e-6, atol=1e-9)
