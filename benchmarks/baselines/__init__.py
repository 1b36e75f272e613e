"""Baselines for the benchmarks: the same snake written without jaxsnake.

- `numpy_scipy`: the closed loop of chapter 2 in NumPy, integrated by SciPy.
- `mujoco_chain`: the planar chain in MuJoCo, rolled out with `mujoco.rollout`.
"""
