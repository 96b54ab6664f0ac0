"""nlvrl: virtual ray lights, lightcuts and photon mapping in media with a
spatially varying refractive index, on Mitsuba 3 and Dr.Jit.

Importing the package

- pins ``DRJIT_LIBLLVM_PATH`` to the newest libLLVM >= 16 when it is unset (and
  raises ImportError with the fix when no usable LLVM exists), unless the
  variant asked for is a CUDA one;
- selects the Mitsuba variant ``llvm_ad_rgb``, unless a variant is already set
  or the environment variable ``NLVRL_VARIANT`` names another (``cuda_ad_rgb``);
- registers every nlvrl plugin (``nlvrl_nonlinear``, ``nlvrl_laser``,
  ``nlvrl_volpath``, ...) with Mitsuba, and registers them again whenever the
  variant changes, so ``mi.load_dict`` finds them in any JIT variant.
"""
import os

from ._llvm import ensure_llvm_path

DEFAULT_VARIANT = "llvm_ad_rgb"
_requested_variant = os.environ.get("NLVRL_VARIANT", "").strip()
if not _requested_variant.startswith("cuda"):
    ensure_llvm_path()

import mitsuba as mi  # noqa: E402  (needs DRJIT_LIBLLVM_PATH first)

from ._plugins import install_plugins, set_variant  # noqa: E402

if mi.variant() is None:
    set_variant(_requested_variant or DEFAULT_VARIANT)
install_plugins()

__version__ = "0.1.0"
__all__ = ["set_variant", "__version__"]
