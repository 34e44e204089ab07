"""Test configuration: every test runs in float64 (accuracy assertions assume it), and the two workers share
a persistent compilation cache: many tests compile the same scenes' chunks (set OTMJAX_TEST_JAX_CACHE to
move it, or to "" to switch it off)."""

import os
import tempfile

import jax

jax.config.update("jax_enable_x64", True)
_cache = os.environ.get("OTMJAX_TEST_JAX_CACHE", os.path.join(tempfile.gettempdir(), "otmjax-test-jax-cache"))
if _cache:
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
