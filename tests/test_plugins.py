"""Components from YAML by import path: a plant and a basis written outside the package,
named as ``module:Name`` beside the config, get what the built-ins get."""
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from conftest import cli

from mwmr_torch.core.config import ConfigError, load
from mwmr_torch.core.registry import Registry

PLUGIN = Path(__file__).parent / "data" / "plugin_lqr"


@pytest.fixture
def plugin(tmp_path):
    """The plugin folder copied somewhere the package knows nothing of; runs start elsewhere."""
    folder = tmp_path / "my_plugins"
    shutil.copytree(PLUGIN, folder)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    return folder, elsewhere


def riccati_weights(k=1.0, c=0.5, b=1.0):
    """W* = (P11, 2·P12, P22) of V* = xᵀPx for q̈ = −kq − cq̇ + bu, Q = I, R = 1 (SciPy's CARE)."""
    A = np.array([[0.0, 1.0], [-k, -c]])
    B = np.array([[0.0], [b]])
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(2), np.eye(1))
    return np.array([P[0, 0], 2 * P[0, 1], P[1, 1]])


def only_run(parent):
    (run,) = [p for p in Path(parent).iterdir() if p.is_dir()]
    return run


def summary(run):
    return json.loads((run / "summary.json").read_text())


def train(config, out, cwd, *extra):
    r = cli("train", str(config), *extra, "--out", str(out), "--no-progress", cwd=cwd)
    assert r.returncode == 0, r.stderr
    return only_run(out)


def test_plugin_plant_and_basis_learn_riccati_weights(plugin, tmp_path):
    folder, elsewhere = plugin
    run = train(folder / "lqr.yaml", tmp_path / "runs", elsewhere)
    s = summary(run)
    W = np.array(s["critic_weights"])
    assert np.abs(W / riccati_weights() - 1).max() < 0.01  # measured: 2e-6
    assert np.abs(np.array(s["actor_weights"]) / riccati_weights() - 1).max() < 0.01
    assert s["components"]["plant.kind"] == {"module": "my_plant", "name": "DampedDoubleIntegrator",
                                             "file": str((folder / "my_plant.py").resolve())}
    assert s["components"]["basis.kind"]["name"] == "Quadratic"
    assert s["components"]["critic.law"] == {"builtin": "normalized_ls"}


def test_plugin_run_resumes_exactly_from_any_folder(plugin, tmp_path):
    folder, elsewhere = plugin
    out = tmp_path / "cut"
    cmd = [sys.executable, "-m", "mwmr_torch.cli", "train", str(folder / "lqr.yaml"), "--set", "duration=6",
           "--set", "checkpoint.seconds=0", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=elsewhere, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not list(out.glob("*/checkpoint.pt")):
        assert proc.poll() is None and time.time() - t0 < 120, proc.communicate()
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 143
    run = only_run(out)
    assert summary(run)["status"] == "interrupted" and summary(run)["t_final"] < 6
    # resumed from a third folder: the plugins are found through the run's config.yaml
    (tmp_path / "third").mkdir()
    r = cli("train", "--resume", str(run), "--no-progress", cwd=tmp_path / "third")
    assert r.returncode == 0, r.stderr
    full = train(folder / "lqr.yaml", tmp_path / "full", elsewhere, "--set", "duration=6")
    a, b = summary(run), summary(full)
    for key in ("wall_seconds", "name"):
        a.pop(key), b.pop(key)
    assert a == b and a["status"] == "completed"


def test_plugin_run_in_float32_completes_within_2_percent(plugin, tmp_path):
    folder, elsewhere = plugin
    run = train(folder / "lqr.yaml", tmp_path / "runs", elsewhere, "--set", "dtype=float32")
    s = summary(run)
    assert s["status"] == "completed"
    assert np.abs(np.array(s["critic_weights"]) / riccati_weights() - 1).max() < 0.02
    assert np.load(run / "trajectory.npz")["Wc"].dtype == np.float32


def test_plugin_per_member_parameter_sweeps_as_one_batch(plugin, tmp_path):
    folder, elsewhere = plugin
    (folder / "k_sweep.yaml").write_text("name: k\nbase: lqr.yaml\nset: {solver.method: dopri5}\n"
                                         "grid: {plant.params.k: [1.0, 3.0]}\n")
    r = cli("sweep", str(folder / "k_sweep.yaml"), "--out", str(tmp_path / "sw"), cwd=elsewhere)
    assert r.returncode == 0, r.stderr
    sweep_dir = only_run(tmp_path / "sw")
    rows = list(__import__("csv").DictReader(open(sweep_dir / "sweep.csv")))
    assert [row["batch_size"] for row in rows] == ["2", "2"]  # declared per member: one batch
    for row in rows:
        s = summary(sweep_dir / row["run"])
        k = float(row["plant.params.k"])
        assert np.abs(np.array(s["critic_weights"]) / riccati_weights(k=k) - 1).max() < 0.01


BAD_PLUGINS = [
    ("plant.kind=no_such_module:Plant", "plant.kind", "cannot import 'no_such_module'"),
    ("plant.kind=my_plant:Nope", "plant.kind", "has no 'Nope'"),
    ("plant.kind=my_plant", "plant.kind", "'module:Name'"),
    ("basis.kind=my_basis:Nope", "basis.kind", "has no 'Nope'"),
    ("plant.params.stiffness=2", "plant.params.stiffness", "takes no such argument"),
    ("plant.x0=[1, 2, 3]", "plant.x0", "2 numbers"),
    ("critic.W0=[1, 2]", "critic.W0", "3 numbers"),
    ("plant.slip=0.1", "plant.slip", "does not apply"),
]


@pytest.mark.parametrize("override,key,text", BAD_PLUGINS)
def test_bad_plugin_input_is_one_line_exit_2_and_no_folder(plugin, tmp_path, override, key, text):
    folder, elsewhere = plugin
    r = cli("train", str(folder / "lqr.yaml"), "--set", override, "--out", str(tmp_path / "runs"), cwd=elsewhere)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"'{key}'" in lines[0] and text in lines[0], lines[0]
    assert not (tmp_path / "runs").exists()


def test_plugin_that_breaks_its_contract_is_named(plugin, tmp_path):
    folder, elsewhere = plugin
    (folder / "bad_plant.py").write_text(
        "import torch\nfrom my_plant import DampedDoubleIntegrator\n\n"
        "class WrongShape(DampedDoubleIntegrator):\n"
        "    def g(self, x):\n        return torch.ones(x.shape[0], 2)\n\n"
        "class Broken:\n    pass\n\n"
        "def raises(**kw):\n    raise RuntimeError('no model here')\n\n"
        "class NotALaw(torch.nn.Module):\n"
        "    def __init__(self, eta_c=1.0, beta=0.1, nu=1.0):\n        super().__init__()\n\n"
        "class Features(torch.nn.Module):\n"
        "    size = 4\n"
        "    def forward(self, x):\n        return x * x\n")
    cases = (("plant.kind=bad_plant:WrongShape", "g(x) must be (1, 2, 1)"),
             ("plant.kind=bad_plant:Broken", "must build a mwmr_torch.plants.ControlAffinePlant"),
             ("plant.kind=bad_plant:raises", "RuntimeError: no model here"),
             ("critic.law=bad_plant:NotALaw", "must build a mwmr_torch.learning.laws.CriticLaw"),
             ("basis.kind=bad_plant:Features", "says size = 4 but returns 2 features"))
    for override, text in cases:
        extra = ["--set", "plant.params={}"] if override.startswith("plant") else []
        # in this process: the config's folder finds the plugins wherever the command runs
        # (test_plugin_run_resumes_exactly_from_any_folder), and a message needs no fresh import
        r = cli("train", str(folder / "lqr.yaml"), "--set", override, *extra, "--out", str(tmp_path / "runs"))
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and text in r.stderr, (override, r.stderr)
    assert not (tmp_path / "runs").exists()


def test_config_folder_is_searched_first_and_recorded(plugin):
    folder, _ = plugin
    cfg = load(folder / "lqr.yaml")
    assert cfg["plugin_path"] == [str(folder.resolve())]


def test_registry_resolves_builtins_and_plugins_alike(plugin):
    folder, _ = plugin
    reg = Registry("thing")

    @reg.register("double")
    def double(x=1):
        return 2 * x

    assert reg.resolve("double", "k").factory(x=3) == 6
    comp = reg.resolve("my_basis:Quadratic", "k", [str(folder)])
    assert comp.factory.__name__ == "Quadratic" and comp.origin["file"].endswith("my_basis.py")
    with pytest.raises(ConfigError, match="must be one of double or 'module:Name'"):
        reg.resolve("triple", "k")
    with pytest.raises(ValueError, match="registered twice"):
        reg.register("double", double)


def test_basis_given_from_python_must_be_given_again_to_resume(tmp_path):
    import torch
    from torch import nn

    from mwmr_torch.apps.train import resume
    from mwmr_torch.apps.train import train as train_py
    from mwmr_torch.core.config import resolve
    from mwmr_torch.io.checkpoint import CheckpointError

    class SquaredLinear(nn.Module):
        def __init__(self, seed):
            super().__init__()
            torch.manual_seed(seed)
            self.lin = nn.Linear(2, 3, bias=False, dtype=torch.float64)

        def forward(self, z):
            return self.lin(z) ** 2

    cfg = resolve({"name": "given", "duration": 0.5, "plant": {"kind": "vl2010", "x0": [1.0, 1.0]},
                   "task": {"kind": "regulation"}, "checkpoint": {"every": 0.2}})
    run = train_py(cfg, tmp_path, progress=False, basis=SquaredLinear(0))
    s = summary(run)
    assert s["components"]["basis.kind"] == {"given": "test_basis_given_from_python_must_be_given_again_to_resume."
                                                      "<locals>.SquaredLinear"}
    s["status"] = "interrupted"
    (run / "summary.json").write_text(json.dumps(s))
    with pytest.raises(CheckpointError, match="basis given from Python"):
        resume(run, progress=False)  # config.yaml names the default basis: that would be the wrong φ
    with pytest.raises(CheckpointError, match="is not the one"):
        resume(run, progress=False, basis=SquaredLinear(1))  # same class and size, other parameters
    assert summary(run)["status"] == "interrupted"
    resume(run, progress=False, basis=SquaredLinear(0))
    assert summary(run)["status"] == "completed"


def test_compare_runs_a_plugin_controller_beside_the_builtins(tmp_path):
    (tmp_path / "my_ctrl.py").write_text(
        "from mwmr_torch.controllers import PDController\n\n"
        "class SoftPD(PDController):\n"
        "    name = 'soft PD'\n"
        "    def __init__(self, task, scale, kp=4.0):\n"
        "        super().__init__(task, kp=kp * scale, kd=2.0 * scale)\n\n"
        "class NotAController:\n"
        "    def __init__(self, task):\n        pass\n")
    config = tmp_path / "cmp.yaml"
    config.write_text((Path(__file__).parent.parent / "configs" / "compare_rho_pos.yaml").read_text()
                      + "compare: {controllers: [pd, {kind: 'my_ctrl:SoftPD', params: {kp: 9.0}}], scales: [0.5, 1.0]}\n")
    r = cli("compare", str(config), "--set", "duration=1.0", "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    (run,) = (tmp_path / "out").iterdir()
    table = json.loads((run / "comparison.json").read_text())["controllers"]
    assert list(table) == ["learned (this paper)", "actor–critic [29]", "PD", "soft PD"]
    assert "of [0.5, 1.0]" in table["soft PD"]["tuning"]
    bad = cli("compare", str(config), "--set", "duration=1.0", "--set", "compare.controllers=['my_ctrl:NotAController']",
              "--out", str(tmp_path / "bad"), cwd=tmp_path)
    assert bad.returncode == 2 and "compare.controllers[0]" in bad.stderr and "TrackingController" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "bad").exists()


def test_a_plugin_plant_that_is_also_the_tasks_model_keeps_each_members_values_across_windows(plugin):
    """Per-member stepping selects rows through functional_call; the plugin plant is reachable as
    `plant` and `task.plant`, and torch's tie handling once left the last row subset's stiffness in
    the module after a window: every member then ran on that one k (found by batch checkpoints)."""
    import torch

    from mwmr_torch.engine.problem import build
    from mwmr_torch.engine.simulation import log_times, simulate

    folder, _ = plugin
    cfgs = [load(folder / "lqr.yaml", ["solver.method=dopri5", f"plant.params.k={k}", "duration=3"]) for k in (1.0, 3.0)]

    def run(window):
        p = build(cfgs)
        L = p.learner
        with torch.no_grad():
            out = simulate(L, p.solver, p.solver.init(L, 0.0, p.y0), log_times(3.0, 0.1, []), lambda *a: False,
                           lead=L.slices["xr"].stop, blowup=1e6, window=window)
        assert L.plant.k.tolist() == [1.0, 3.0]
        return L.unpack(out.state.y, "Wc"), out.state.member_nfev.tolist()
    (w_one, n_one), (w_many, n_many) = run(None), run(3)
    assert n_one == n_many and torch.equal(w_one, w_many)


def test_a_class_keeping_nn_modules_constructor_takes_no_arguments_after_dynamo_wrapped_it():
    """torch._dynamo, once it has compiled something, wraps nn.Module.__init__ in a
    (*args, **kwargs) function: a plant without a constructor of its own then looked as if it
    took any keyword, and a wrong key reached it as a TypeError instead of this message."""
    import torch

    torch.compile(lambda x: x + 1)(torch.ones(1))
    from mwmr_torch.engine.problem import build

    with pytest.raises(ConfigError, match="plant.params.m.*takes no such argument"):
        build(load(Path(__file__).parents[1] / "configs" / "vl2010_nonlinear.yaml", ["plant.params.m=1"]))
