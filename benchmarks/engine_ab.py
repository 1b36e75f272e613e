"""A/B timing of `jaxsnake.sweep` across two source trees, one fresh process per figure.

Run it once per tree, interleaved, with the tree to time first on `PYTHONPATH`:

    PYTHONPATH=/path/to/other/checkout python benchmarks/engine_ab.py per_rollout coulomb
    python benchmarks/engine_ab.py per_rollout coulomb

Arguments: the engine (`shared` or `per_rollout`) and the friction law (`viscous`: W's
c_t = 1, c_n = 10 over 10 s; `coulomb`: smoothed Coulomb, mu_t = 0.1, mu_n = 1, smoothing
1e-3, over 1 s), on B = 64 W gaits. It prints the commit of the tree timed and the least process CPU time of
five runs after a warm-up, per rollout, which is steadier than wall time on a shared machine.
"""

import os
import subprocess
import sys
import time

os.environ.setdefault(
    "XLA_FLAGS", "--xla_force_host_platform_device_count=2 --xla_cpu_multi_thread_eigen=false"
)
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import jaxsnake as js  # noqa: E402

rng = np.random.default_rng(0)
B = 64
fr = (
    js.CoulombFriction(0.1, 1.0, smoothing=1e-3)
    if sys.argv[2] == "coulomb"
    else js.ViscousFriction(1.0, 10.0)
)
robot = js.SnakeRobot(10, 0.07, 1.0, fr)
gait = js.LateralUndulation(
    rng.uniform(0.2, 0.6, B), rng.uniform(1, 3, B), rng.uniform(0.3, 0.9, B)
)
c = js.LinearisingPD(20.0, 5.0)
t1 = 1.0 if sys.argv[2] == "coulomb" else 10.0
kw = dict(engine=sys.argv[1], ts=[t1])
js.sweep(robot, gait, c, t1, **kw)
# The commit of the source tree jaxsnake was imported from.
tree = subprocess.run(
    ["git", "-C", os.path.dirname(js.__file__), "rev-parse", "--short", "HEAD"],
    capture_output=True,
    text=True,
).stdout.strip()
ts = []
for _ in range(5):
    t = time.process_time()
    tr = js.sweep(robot, gait, c, t1, **kw)
    tr.x.block_until_ready()
    ts.append(time.process_time() - t)
print(
    tree,
    sys.argv[1],
    sys.argv[2],
    f"{1e3 * min(ts) / B:.3f} ms/rollout",
    int(tr.num_steps.max()),
)
