"""Suite-wide test settings, applied before anything imports JAX.

Compile time dominates this suite on a 2-core CPU (the programs are big, the test data tiny):

* XLA's CPU backend is asked for its cheapest code generation
  (`--xla_backend_optimization_level=0`: about a third less wall time for the expert rollouts,
  no change in results beyond float reassociation);
* JAX's persistent compilation cache is on, in a fresh folder per session, so a program that
  another test or a CLI subprocess already compiled (every factory run builds the same jitted
  tick anew) is loaded instead of compiled again.

Subprocesses started by tests inherit both. Set XLA_FLAGS / JAX_COMPILATION_CACHE_DIR yourself
to override.
"""

import os
import tempfile

if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="radar-mjx-jax-cache-")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
