"""Suite-wide test settings, applied before anything imports JAX.

Compile time dominates this suite on a 2-core CPU (the programs are big, the test data tiny),
so XLA's CPU backend is asked for its cheapest code generation
(`--xla_backend_optimization_level=0`: about a third less wall time for the expert rollouts,
no change in results beyond float reassociation). Subprocesses started by tests inherit it.
Set XLA_FLAGS yourself to override.
"""

import os

if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()
