"""empc's layout: no import cycle, the reference model only in its own package, user models.

* The import graph is read from the sources (every ``import`` statement, at module level or
  inside a function: a lazy import is still a dependency) and checked for cycles twice: between
  modules, and between packages (each sub-package of ``empc`` one node, each top-level module
  its own node), which is where ``observer`` <-> ``codegen`` and ``config`` <->
  ``config_controller`` used to meet.
* The word ``nutrunner`` appears in ``empc/`` only inside ``empc/models/nutrunner/`` and in the
  registry (``empc/models/__init__.py``).
* A toy plant model defined here, outside empc, goes through ``empc build`` and its C compiles.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "empc"

#: Files left out of the checks, named here so that an exception is visible (none today).
PENDING: set[str] = set()
COMPAT: set[str] = set()


def _modname(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Modules of empc imported anywhere in ``path`` (relative imports resolved)."""
    mod = _modname(path)
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "empc"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "empc":
                continue
            out.add(target)
            for a in node.names:  # "from . import x" imports the module x
                out.add(f"{target}.{a.name}")
    # a module always needs its enclosing packages (Python initialises them first): those
    # edges are no cycle
    return {t for t in out if not (mod == t or mod.startswith(t + "."))}


def _graph():
    files = {p for p in PKG.rglob("*.py") if str(p.relative_to(ROOT)) not in PENDING | COMPAT}
    mods = {_modname(p): p for p in files}
    g = {m: {t for t in _imports(p) if t in mods and t != m} for m, p in mods.items()}
    return g


def _cycle(g: dict[str, set[str]]) -> list[str] | None:
    color, stack = {}, []

    def visit(u):
        color[u] = 1
        stack.append(u)
        for v in sorted(g.get(u, ())):
            if color.get(v) == 1:
                return stack[stack.index(v):] + [v]
            if v not in color:
                c = visit(v)
                if c:
                    return c
        color[u] = 2
        stack.pop()
        return None

    for u in sorted(g):
        if u not in color:
            c = visit(u)
            if c:
                return c
    return None


def _package(mod: str, pkgs: set[str]) -> str:
    """The innermost sub-package of empc holding ``mod`` (a top-level module is its own node)."""
    parts = mod.split(".")
    for k in range(len(parts), 1, -1):
        cand = ".".join(parts[:k])
        if cand in pkgs and cand != "empc":
            return cand
    return mod


def test_no_import_cycle_between_modules():
    assert _cycle(_graph()) is None, " -> ".join(_cycle(_graph()))


def test_no_import_cycle_between_packages():
    g = _graph()
    pkgs = {_modname(p) for p in PKG.rglob("__init__.py")}
    pg: dict[str, set[str]] = {}
    for u, vs in g.items():
        pu = _package(u, pkgs)
        pg.setdefault(pu, set())
        pg[pu] |= {_package(v, pkgs) for v in vs} - {pu}
    c = _cycle(pg)
    assert c is None, " -> ".join(c)


def test_the_reference_model_is_named_only_in_its_package_and_the_registry():
    hits = []
    for p in sorted(PKG.rglob("*")):
        rel = str(p.relative_to(ROOT))
        if p.is_dir() or p.suffix not in (".py", ".j2", ".c", ".h") or rel in PENDING | COMPAT:
            continue
        if rel.startswith("empc/models/nutrunner/") or rel == "empc/models/__init__.py":
            continue
        for k, line in enumerate(p.read_text().splitlines(), 1):
            if re.search("nutrunner", line, re.I):
                hits.append(f"{rel}:{k}: {line.strip()}")
    assert not hits, "\n".join(hits)


# ----------------------------------------------------------------------------- a user's model

TOY = '''
name = "toy"
[plant]
model = "toy_cart"
mass = 2.0
[sampling]
Ts = 0.05
internal_step = 0.005
[sensor]
noise_std = { p = 0.01 }
[controller]
initial_phase = "push"
[controller.phases.push]
model = "cart"
references = { p_ref = 0.5 }
[controller.phases.push.mpc]
Hp = 5
inputs = [ { name = "F", lower = -1.0, upper = 1.0, R = 0.1 } ]
box = { p = [-2.0, 2.0], v = [-2.0, 2.0] }
tracks = [ { signal = "p", weight = 1.0, reference = "p_ref" } ]
references = { p_ref = [-1.0, 1.0] }
[controller.phases.hold]
model = "cart"
references = { p_ref = 0.0 }
[controller.phases.hold.mpc]
Hp = 5
inputs = [ { name = "F", lower = -1.0, upper = 1.0, R = 0.1 } ]
box = { p = [-2.0, 2.0], v = [-2.0, 2.0] }
tracks = [ { signal = "p", weight = 1.0, reference = "p_ref" } ]
references = { p_ref = [-1.0, 1.0] }
[[controller.switches]]
name = "settle"
from = "push"
to = "hold"
guard = "time_in_phase >= 1.0"
'''


def _toy_model():
    """A frictionless cart of mass ``m`` (``plant.mass``): p' = v, v' = F/m, measured p.

    Written against the documented interface only; its defaults (sensor range, observer
    Qw and state ranges) come from the model, so the config does not give them.
    """
    from empc.configtext import ConfigError
    from empc.hybrid import HybridPlant, Mode
    from empc.models.base import ObserverDefaults, ParsedPlant, PlantModel, SensorDefaults
    from empc.params import Parameter, ParameterTable

    class ToyCart(PlantModel):
        name = "toy_cart"
        description = "a cart pushed by a force"

        def _ab(self, m):
            return np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0 / m]])

        def parse_plant(self, raw, error=ConfigError):
            for k in raw:
                if k not in ("model", "mass"):
                    raise error(f"plant.{k}: unknown key; allowed here: mass, model")
            m = raw.get("mass", 1.0)
            if isinstance(m, bool) or not isinstance(m, (int, float)) or not m > 0:
                raise error(f"plant.mass: must be a number > 0, got {m!r}")
            A, B = self._ab(float(m))
            mode = Mode("cart", ("p", "v"), A, B, np.array([[1.0, 0.0]]), np.zeros((1, 1)), np.zeros(2))
            plant = HybridPlant("toy_cart", (mode,), (), "cart", np.zeros(2), ("F",), ("p",))
            params = ParameterTable((Parameter("mass", float(m), "kg", "user", "cart mass"),))
            return ParsedPlant(plant, params, "", None)

        def sensor_defaults(self, plant, params, outputs):
            return SensorDefaults({o: 0.0 for o in outputs}, {o: 0.0 for o in outputs}, 0.0,
                                  {"p": (-5.0, 5.0)})

        def design_model(self, plant, params, model, variant, where):
            if model != "cart":
                raise ValueError(f"{where}.model: the toy cart has design model 'cart', got {model!r}")
            A, B = self._ab(params.value("mass"))
            return A, B, np.array([[1.0, 0.0]]), np.zeros((1, 1)), ("p", "v")

        def observer_defaults(self, params, model, variant):
            return ObserverDefaults((1e-6, 1e-4), (4.0, 4.0), None)

    return ToyCart()


@pytest.fixture
def toy():
    from empc import models
    m = models.register(_toy_model())
    yield m
    models.unregister(m.name)


def test_a_user_registered_model_goes_through_empc_build(toy, tmp_path, capsys):
    from empc.cli import main
    from empc.config import ConfigError, parse_config

    cfg_path = tmp_path / "toy.toml"
    cfg_path.write_text(TOY)
    cfg = parse_config(TOY)
    assert cfg.model == "toy_cart" and cfg.plant_model is toy and cfg.sensor_range == ((-5.0, 5.0),)
    with pytest.raises(ConfigError, match=r"plant.mass: must be a number > 0, got -1"):
        parse_config(TOY.replace("mass = 2.0", "mass = -1"))
    with pytest.raises(ConfigError, match=r"controller.phases.push.model: the toy cart has design model 'cart'"):
        parse_config(TOY.replace('model = "cart"', 'model = "boat"', 1))
    out = tmp_path / "gen"
    assert main(["build", str(cfg_path), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "push" in printed and "hold" in printed
    assert (out / "toy.h").exists() and (out / "toy_push_law.c").exists() and (out / "build.json").exists()

    # the generated C compiles strictly and runs: below the reference the step pushes forward
    import json

    from empc.build import build
    from empc.cosim import compile_controller
    from empc.sim import Sample

    desc = json.loads((out / "build.json").read_text())
    assert [p["name"] for p in desc["phases"]] == ["push", "hold"]
    assert all(p["regions"] >= 1 for p in desc["phases"])
    ctl = compile_controller(cfg, build(cfg, tmp_path / "again"), tmp_path / "cffi")
    for k in range(3):
        u = ctl.step(Sample(k, k * cfg.Ts, np.zeros(1), np.zeros(2), "cart", {}))
        assert ctl.status == 0 and 0.0 < u[0] <= 1.0, (k, u, ctl.status)


def test_registry_refuses_bad_and_duplicate_models(toy):
    from empc import models
    with pytest.raises(ValueError, match="exists"):
        models.register(_toy_model())
    with pytest.raises(ValueError, match="is not an empc.models.base.PlantModel"):
        models.register(object())
    with pytest.raises(KeyError, match="unknown model 'nope'"):
        models.get_model("nope")
    assert "toy_cart" in models.model_names() and "linear" in models.model_names()


# ----------------------------------------------------------------------------- packaging

def test_no_symlink_is_tracked():
    """The package data (templates, C runtime) are real folders inside empc/: a checkout
    without symlink support gets the same tree."""
    import subprocess
    out = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-s"], capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    links = [l.split("\t", 1)[1] for l in out.stdout.splitlines() if l.startswith("120000")]
    assert not links, links


def test_the_packaged_default_config_is_the_example():
    """``empc/data/nutrunner.toml`` (package data, the default config) is a real file, kept
    identical to ``examples/nutrunner.toml``."""
    assert (PKG / "data" / "nutrunner.toml").read_bytes() == (ROOT / "examples" / "nutrunner.toml").read_bytes()


def test_the_wheel_carries_templates_and_runtime_and_renders_from_them(tmp_path):
    import subprocess
    import sys
    import zipfile

    r = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q", "-w",
                        str(tmp_path / "whl")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    whl = next((tmp_path / "whl").glob("empc-*.whl"))
    names = set(zipfile.ZipFile(whl).namelist())
    for n in ("empc/templates/law.h.j2", "empc/templates/controller.c.j2", "empc/c_runtime/empc_types.h",
              "empc/c_runtime/empc_obs_f32.c", "empc/c_runtime/empc_obs_kernels.h", "empc/c_runtime/host/empc_mpqp_kernel.c",
              "empc/models/nutrunner/model.py", "empc/data/nutrunner.toml"):
        assert n in names, n
    # unpacked on its own (no checkout on the path), it finds its data and renders a header
    site = tmp_path / "site"
    zipfile.ZipFile(whl).extractall(site)
    code = ("import empc, empc.runtime as rt, empc.codegen.render as r;"
            "assert str(site) in empc.__file__, empc.__file__;"
            "t = r.environment().get_template('law.h.j2');"
            "print(rt.STATUS_FALLBACK, rt.CTL_MAX_THETA, len(r.runtime_sources(['empc_types.h'])))")
    env = {k: v for k, v in __import__("os").environ.items() if k != "PYTHONPATH"}
    r = subprocess.run([sys.executable, "-c", f"site = {str(site)!r}; " + code], capture_output=True,
                       text=True, cwd=tmp_path, env={**env, "PYTHONPATH": str(site)})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["64", "48", "1"]
