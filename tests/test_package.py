"""Package set-up: plugins survive variant switches, and bad LLVM or variant
settings fail at import with errors that say what to do.

Each check runs in a subprocess so this test process keeps llvm_ad_rgb and
its own environment. The plugin check relies on every module in
``nlvrl._plugins.PLUGIN_MODULES`` defining ``PLUGIN_NAME`` (the name it
registers) and ``PLUGIN_KIND`` (``"integrator"``, ``"medium"``, ``"emitter"``, ...).
"""
import importlib
import json
import os
import pathlib
import subprocess
import sys
import textwrap
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]

# After each switch, report for every plugin module: is one of its classes
# derived from the current variant's base class (so it was re-imported), and
# does Mitsuba find the plugin name?
VARIANT_SWITCH_SCRIPT = textwrap.dedent("""
    import json, sys
    import nlvrl
    import mitsuba as mi
    from nlvrl import _plugins

    BASE_CLASSES = {"integrator": "Integrator", "medium": "Medium", "emitter": "Emitter",
                    "phase": "PhaseFunction", "bsdf": "BSDF", "shape": "Shape", "texture": "Texture"}
    report = {"initial_variant": mi.variant(), "checks": []}
    for variant in sys.argv[1:]:
        nlvrl.set_variant(variant)
        if not variant.startswith(("llvm", "cuda")):
            continue  # plugins are for JIT variants only
        for module_name in _plugins.PLUGIN_MODULES:
            module = sys.modules[module_name]
            check = {"variant": variant, "module": module_name,
                     "name": getattr(module, "PLUGIN_NAME", None),
                     "kind": getattr(module, "PLUGIN_KIND", None)}
            base = getattr(mi, BASE_CLASSES.get(check["kind"], ""), None)
            check["rebound"] = base is not None and any(
                isinstance(c, type) and c.__module__ == module_name and issubclass(c, base)
                for c in vars(module).values())
            try:
                check["constructed"] = isinstance(mi.load_dict({"type": check["name"]}), base)
                check["error"] = ""
            except Exception as error:
                check["constructed"], check["error"] = False, str(error)
            report["checks"].append(check)
    print(json.dumps(report))
""")


def run_python(code, *args, **env_overrides):
    """Run ``code`` in a fresh interpreter with NLVRL_VARIANT unset and
    ``env_overrides`` applied; return the CompletedProcess."""
    env = {k: v for k, v in os.environ.items() if k != "NLVRL_VARIANT"}
    env.update(env_overrides)
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          env=env, cwd=ROOT, timeout=120)


def test_plugins_stay_usable_across_variant_switches():
    variants = ["scalar_rgb", "llvm_ad_rgb", "llvm_ad_mono", "llvm_ad_rgb"]
    result = run_python(VARIANT_SWITCH_SCRIPT, *variants)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.splitlines()[-1])
    assert report["initial_variant"] == "llvm_ad_rgb"
    from nlvrl import _plugins
    assert len(report["checks"]) == 3 * len(_plugins.PLUGIN_MODULES)
    for check in report["checks"]:
        where = f"{check['module']} after switching to {check['variant']}"
        assert check["name"] and check["kind"], f"{where}: define PLUGIN_NAME and PLUGIN_KIND"
        assert check["rebound"], f"{where}: no class derives from the variant's {check['kind']} base"
        assert "not found" not in check["error"], f"{where}: Mitsuba does not know {check['name']}"
        if check["kind"] == "integrator":
            # Integrators have defaults for every parameter; others may need some.
            assert check["constructed"], f"{where}: {check['error']}"


def test_unusable_llvm_fails_at_import_with_the_fix():
    result = run_python("import nlvrl", DRJIT_LIBLLVM_PATH="/nonexistent/libLLVM.so")
    assert result.returncode != 0
    assert "ImportError" in result.stderr
    assert "/nonexistent/libLLVM.so" in result.stderr
    assert "apt-get install -y libllvm19" in result.stderr


def test_unknown_variant_fails_naming_the_variable_and_choices():
    result = run_python("import nlvrl", NLVRL_VARIANT="foo")
    assert result.returncode != 0
    assert "ValueError" in result.stderr
    assert "NLVRL_VARIANT" in result.stderr and "'foo'" in result.stderr
    assert "llvm_ad_rgb" in result.stderr and "cuda_ad_rgb" in result.stderr


def test_variant_from_the_environment():
    result = run_python("import nlvrl, mitsuba as mi; print(mi.variant())", NLVRL_VARIANT="llvm_ad_mono")
    assert result.returncode == 0, result.stderr
    assert result.stdout.split()[-1] == "llvm_ad_mono"


def test_console_script_points_at_main():
    with open(ROOT / "pyproject.toml", "rb") as file:
        target = tomllib.load(file)["project"]["scripts"]["nlvrl"]
    module_name, _, function = target.partition(":")
    assert callable(getattr(importlib.import_module(module_name), function))



def test_bench_figures_print_null_not_nan():
    """JSON has no NaN: a figure without a baseline value has ratio null, and non-finite extras
    become null."""
    import json
    from nlvrl.bench import Figure
    figure = Figure("x", 1.0, "s", "none", 0.0, {"spread": float("nan"), "series": [1.0, float("inf")]})
    assert json.loads(json.dumps(figure.as_dict(), allow_nan=False)) == {
        "name": "x", "value": 1.0, "unit": "s", "baseline": "none", "baseline_value": 0.0, "ratio": None,
        "spread": None, "series": [1.0, None]}
