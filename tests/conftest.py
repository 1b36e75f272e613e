"""pytest's set-up for the jaxsnake tests: float64 on, and this folder importable.

float64 is switched on before any test module imports JAX, so that comparisons against
the NumPy reference can be made to ~1e-9 relative; float32 checks build their inputs
explicitly as float32. The shared helpers are in `helpers.py`.
"""

from __future__ import annotations

import os
import sys

import jax

jax.config.update("jax_enable_x64", True)

# `helpers` and `reference` live beside this file; make them importable whatever
# pytest's import mode.
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
