"""docs/CONFIG.md is the schema's: generated from config.SCHEMA, every key described, nothing else."""
from conftest import ROOT

from mwmr_torch.core.config import SCHEMA, _leaves
from mwmr_torch.engine.config_doc import KEY_DOCS, reference


def test_every_schema_key_has_a_description_and_no_description_is_of_a_key_that_is_gone():
    keys = {".".join(p) for p, _ in _leaves(SCHEMA)}
    assert keys - set(KEY_DOCS) == set(), "keys without a description"
    assert set(KEY_DOCS) - keys == set(), "descriptions of keys the schema no longer has"


def test_the_config_reference_is_the_schemas():
    on_disk = (ROOT / "docs" / "CONFIG.md").read_text()
    assert on_disk == reference(), "docs/CONFIG.md is stale: python -m mwmr_torch.engine.config_doc > docs/CONFIG.md"
    for path, _key in _leaves(SCHEMA):  # every key is a row with its default
        assert f"| `{'.'.join(path)}` |" in on_disk
    assert "milliseconds" in on_disk and "docs/CONFIG.md" in (ROOT / "README.md").read_text()
