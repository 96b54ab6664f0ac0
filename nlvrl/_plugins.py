"""Plugin registration that follows Mitsuba's variant.

Mitsuba's Python plugin classes derive from variant-specific base classes
(``mi.SamplingIntegrator`` of the variant in force), so each plugin module is
(re-)imported after every variant change, which re-runs its
``mi.register_*`` line. Only JIT variants get the plugins: they are written
for vectorised Dr.Jit types.
"""
import importlib
import sys

import drjit as dr
import mitsuba as mi

# Every module that ends in a ``mi.register_*`` call.
PLUGIN_MODULES = (
    "nlvrl.media.nonlinear",
    "nlvrl.emitters.laser",
    "nlvrl.integrators.volpath",
    "nlvrl.integrators.vpm",
    "nlvrl.integrators.vrl",
    "nlvrl.integrators.lighttrace",
)


def set_variant(name):
    """Select a Mitsuba variant by name with an error that lists the choices."""
    if not isinstance(name, str) or name not in mi.variants():
        jit = [v for v in mi.variants() if v.startswith(("llvm", "cuda"))]
        raise ValueError(f"nlvrl: unknown variant {name!r} (from NLVRL_VARIANT or the caller); "
                         f"allowed: {', '.join(jit)}")
    mi.set_variant(name)


def _register_for_current_variant():
    if mi.variant() is None or not dr.is_jit_v(mi.Float):
        return
    for module_name in PLUGIN_MODULES:
        if module_name in sys.modules:
            importlib.reload(sys.modules[module_name])
        else:
            importlib.import_module(module_name)


def _on_variant_change(old, new):
    if new is not None and new != old:
        _register_for_current_variant()


_installed = False


def install_plugins():
    """Register the plugins now and after every later variant change (once)."""
    global _installed
    _register_for_current_variant()
    if not _installed:
        mi.detail.add_variant_callback(_on_variant_change)
        _installed = True
