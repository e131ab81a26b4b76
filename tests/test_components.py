"""A built-in and a plugin component are declared and configured the same way: parameters are the
component's signature (defaults included), written in its section or under ``params``, checked by
the component's own ``schema``, per member where it says so; the config reference lists them from
the component itself."""
from pathlib import Path

import pytest
import torch

from mwmr_torch.core.config import ConfigError, load, param
from mwmr_torch.core.registry import Component
from mwmr_torch.engine.components import REGISTRIES
from mwmr_torch.engine.config_doc import arg_docs, reference
from mwmr_torch.engine.problem import CONTEXT, applicable, build

ROOT = Path(__file__).parent.parent
EXAMPLE = ROOT / "examples" / "plugin_basis"
VRABIE = ROOT / "configs" / "vrabie2009.yaml"


def basis_of(cfg):
    return build(cfg).learner.basis


def phi(basis, seed=0):
    z = torch.randn(7, basis.in_dim, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return basis.value_and_jacobian(z)[0]


def test_a_plugins_parameters_in_the_section_or_under_params_build_the_same_component():
    flat = load(EXAMPLE / "config.yaml", ["basis.degree=3", "basis.scale=1.5"])
    nested = load(EXAMPLE / "config.yaml", ["basis.degree=null", "basis.scale=null", "basis.params={degree: 3, scale: 1.5}"])
    a, b = basis_of(flat), basis_of(nested)
    assert a.size == b.size == 9  # the pairs 1 ≤ i + j ≤ 3
    assert torch.equal(phi(a), phi(b))
    # null takes the signature's default (degree 4: 14 terms), as it does for a built-in
    assert basis_of(load(EXAMPLE / "config.yaml", ["basis.degree=null"])).size == 14


def test_a_builtins_parameters_under_params_equal_those_in_the_section():
    flat = load(VRABIE, ["basis.kind=polynomial", "basis.degrees=[2, 4]"])
    nested = load(VRABIE, ["basis.kind=polynomial", "basis.degrees=null", "basis.params={degrees: [2, 4]}"])
    a, b = basis_of(flat), basis_of(nested)
    assert a.size == b.size == 3 + 5
    assert torch.equal(phi(a), phi(b))


@pytest.mark.parametrize("sets, key, text", [
    # a typo: the closest parameter the component takes, built-in and plugin alike
    (["basis.kind=polynomial", "basis.degree=null", "basis.scale=null", "basis.degres=[2]"], "basis.degres",
     "did you mean 'basis.degrees'?"),
    (["basis.degre=3"], "basis.degre", "did you mean 'basis.degree'?"),
    # the component's schema, with the framework's messages
    (["basis.kind=rbf", "basis.degree=null", "basis.scale=null", "basis.centres=[[0, 0]]", "basis.width=-1"],
     "basis.width", "must be positive"),
    (["basis.scale=-1"], "basis.scale", "must be positive"),
    (["basis.degree=0"], "basis.degree", "from 1 to 12"),
    (["basis.kind=mlp", "basis.degree=null", "basis.scale=null", "basis.activation=relu"], "basis.activation",
     "tanh, softplus, silu, sigmoid"),
    # the other component's parameter, when switching components without nulling it
    (["basis.kind=mlp"], "basis.degree", "basis.degree=null"),
    (["critic.beta=1.0"], "critic.beta", "must be in [0, 1)"),
    (["probing.kind=paper", "probing.channels=odd"], "probing.channels", "same, shifted"),
    # what the problem gives is not set in a config
    (["basis.z_dim=3"], "basis.z_dim", "is the problem's"),
    # set twice
    (["basis.params={degree: 3}"], "basis.params.degree", "set it once"),
    # a parameter of another component
    (["critic.law=gradient"], "critic.beta", "does not apply to gradient"),
])
def test_a_bad_parameter_is_one_message_naming_its_key(sets, key, text):
    with pytest.raises(ConfigError) as err:
        build(load(EXAMPLE / "config.yaml", sets))
    assert err.value.key == key and text in str(err.value), str(err.value)


def test_a_plugin_declares_per_member_parameters_as_a_builtin_does(tmp_path):
    (tmp_path / "scaled.py").write_text(
        "from mwmr_torch.core.config import param\n"
        "from mwmr_torch.learning.probing import PaperProbing\n\n"
        "class Scaled(PaperProbing):\n"
        "    per_member = ('gain',)\n"
        "    schema = {'gain': param(bound='non_negative')}\n"
        "    def __init__(self, input_dim, gain=1.0):\n"
        "        super().__init__(input_dim, scale=gain)\n")
    config = tmp_path / "c.yaml"
    config.write_text(VRABIE.read_text() + "\nprobing: {kind: 'scaled:Scaled', gain: 0.5}\n")
    cfgs = [load(config, [f"probing.gain={g}"]) for g in (0.5, 2.0)]
    problem = build(cfgs)  # one batch: members differ in a declared parameter
    assert problem.learner.probing.scale.tolist() == [0.5, 2.0]
    with pytest.raises(ConfigError, match="must be non-negative") as err:
        build(load(config, ["probing.gain=-1"]))
    assert err.value.key == "probing.gain"
    # the HParams view holds the parameters the run used, the defaults included
    assert applicable(load(config))["probing"] == {"kind": "scaled:Scaled", "gain": 0.5}
    assert applicable(load(VRABIE, ["basis.kind=polynomial"]))["basis"]["degrees"] == [2]


def test_the_config_reference_lists_every_builtins_parameters_from_the_component_itself():
    text = reference()
    for ckey, registry in REGISTRIES.items():
        for name in registry.names():
            comp = registry.resolve(name, ".".join(ckey))
            assert f"### `{'.'.join(ckey)}: {name}`" in text
            docs = arg_docs(comp.factory)
            for p in set(comp.parameters()) - CONTEXT.get(ckey, set()) - {"seed"}:
                assert p in docs, f"{name}: parameter {p} has no Args entry"
                assert f"| `{p}` |" in text
    # the section of one built-in, its defaults from the signature and its checks from its schema
    staf = text.split("### `basis.kind: staf`")[1].split("###")[0]
    assert "| `dbar` | 1e-05 | number(s), positive |" in staf and "| `v2` | 1.0 | number(s), non-negative |" in staf


def test_a_schema_entry_is_a_check_not_a_default():
    entry = param(bound="positive")
    assert entry.default is None and entry.bound == "positive"
    comp = Component(lambda a=2.0, b=None: None, "f")
    assert comp.parameters() == {"a": 2.0, "b": None} and comp.schema == {}
