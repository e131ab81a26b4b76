"""Every command the README and docs show runs as written (shortened where the full run is a
slow claim), and every config file they name exists and loads (and is written back as the
pure-Python YAML emitter writes it): examples that cannot rot."""
import math
import re
import shlex

import pytest
import yaml
from conftest import CONFIGS, ROOT, cli

from mwmr_torch.core.config import dump, load, parse_yaml

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "examples").glob("*/README.md"))]


def shell_commands():
    """``mwmr-torch …`` lines of the docs' ```bash blocks (comments stripped; loops with
    shell variables skipped), as (document, argv)."""
    out = []
    for doc in DOCS:
        for block in re.findall(r"```bash\n(.*?)```", doc.read_text(), re.S):
            for line in block.splitlines():
                line = line.split("#", 1)[0].strip().replace("runs/<run folder>", "RUN_DIR")
                if line.startswith("mwmr-torch ") and "$" not in line and not line.endswith("\\"):
                    out.append((doc.relative_to(ROOT).as_posix(), shlex.split(line)[1:]))
    return out


COMMANDS = shell_commands()


def _distinct(commands):
    """Each command once (the README and a doc showing the same line run it once), with the
    documents that show it joined by ``+``."""
    docs: dict[tuple, list[str]] = {}
    for d, a in commands:
        docs.setdefault(tuple(a), []).append(d)
    return [("+".join(dict.fromkeys(ds)), list(a)) for a, ds in docs.items()]


DISTINCT = _distinct(COMMANDS)
# solver.compile=true compiles the stepping loop (~20–40 s the first time): behind the slow marker
PARAMS = [pytest.param(d, a, marks=pytest.mark.slow) if "solver.compile=true" in a else (d, a) for d, a in DISTINCT]


def test_the_docs_show_commands():
    assert ("README.md", ["train", "configs/repro_rho_pos.yaml"]) in COMMANDS  # the main job
    assert len(COMMANDS) >= 6


@pytest.mark.parametrize("doc,argv", PARAMS, ids=[f"{d}:{' '.join(a)}" for d, a in DISTINCT])
def test_documented_command_runs(tmp_path, monkeypatch, doc, argv):
    """Shortened to 0.3 s simulated (the full runs are the slow tests' claims); a RUN_DIR or
    ``runs/<run folder>`` placeholder gets a fresh short run of the robot. Run from the
    repository's root, as the docs' relative paths are written: in this process, except the
    examples' commands, whose plugins a process of their own imports afresh from their folder."""
    argv = list(argv)
    monkeypatch.chdir(ROOT)
    own_process = any(a.startswith("examples/") for a in argv)
    if "RUN_DIR" in argv or argv[0] == "table":  # a folder the docs' earlier commands would have made
        r = cli("train", "configs/repro_rho_pos.yaml", "--set", "duration=0.3", "--out", str(tmp_path / "r"),
                "--no-progress")
        assert r.returncode == 0, r.stderr
        (run,) = (tmp_path / "r").iterdir()
        argv = [str(run) if a == "RUN_DIR" else a for a in argv]
        if argv[0] == "table":
            argv = ["table", str(tmp_path / "r")]
    if argv[0] in ("train", "compare") and "--resume" not in argv:
        argv += ["--set", "duration=0.3", "--out", str(tmp_path / "out")]
        argv += ["--no-progress"] if argv[0] == "train" else []
    if argv[0] == "iterate":
        argv += ["--set", "duration=0.3", "--iterations", "1", "--points", "200"]
    if argv[0] == "optimum":  # the robot's 150-s optimum takes minutes: the same command over 0.3 s
        argv += ["--horizon", "0.3", "--no-progress"]
    if argv[0] == "bench":  # the suite's first problem × first basis, 0.3 s
        argv = ["bench", str(_short_suite(ROOT / argv[1], tmp_path)), "--out", str(tmp_path / "out"), "--no-progress"]
    r = cli(*argv, cwd=ROOT if own_process else None, timeout=900)
    assert r.returncode == 0, (doc, argv, r.stderr[-2000:])


def _short_suite(path, tmp_path):
    import yaml

    spec = yaml.safe_load(path.read_text())
    (name, problem), (bname, basis) = next(iter(spec["problems"].items())), next(iter(spec["bases"].items()))
    problem = {"config": problem} if isinstance(problem, str) else dict(problem)
    problem["config"] = str((path.parent / problem["config"]).resolve())
    problem["set"] = {**problem.get("set", {}), "duration": 0.3, "solver.compile": False}  # a 0.3-s cell: no compile
    out = tmp_path / "short_suite.yaml"
    out.write_text(yaml.safe_dump(dict(spec, problems={name: problem}, bases={bname: basis})))
    return out


def test_every_config_the_docs_name_exists_and_loads():
    named = set()
    for doc in DOCS:
        named |= set(re.findall(r"\b((?:configs|examples|tests/data)/[\w/.-]+\.yaml)\b", doc.read_text()))
    assert "configs/repro_rho_pos.yaml" in named and "examples/two_link/two_link.yaml" in named
    for path in sorted(named):
        if "sweeps/" in path or "bench/" in path:  # a sweep file or a bench suite, not a config
            assert (ROOT / path).is_file(), path
            continue
        cfg = load(ROOT / path)
        assert cfg["duration"] > 0, path


@pytest.mark.parametrize("name", sorted(p.name for p in CONFIGS.glob("*.yaml")))
def test_config_text_is_the_pure_python_emitters_and_reads_back(name):
    # dump() takes libyaml's emitter where it exists: the text must be what yaml.safe_dump writes
    cfg = load(CONFIGS / name)
    cfg["extra"] = {"inf": math.inf, "neg": -math.inf, "s": "a: b # c", "nested": [[1.0, 2], {"k": None}]}
    text = dump(cfg)
    assert text == yaml.safe_dump(cfg, sort_keys=False, default_flow_style=None)
    back = parse_yaml(text)
    assert back["extra"]["inf"] == math.inf and back["extra"]["s"] == "a: b # c" and back["duration"] == cfg["duration"]
