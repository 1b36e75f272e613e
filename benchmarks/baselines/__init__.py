"""Baselines for the benchmarks: the same snake written without jaxsnake.

- `numpy_scipy`: the closed loop of chapter 2 in NumPy, integrated by SciPy.
- `mujoco_chain`: the planar chain in MuJoCo, rolled out with `mujoco.rollout`.
- `mujoco_contact`: the chain resting on a ground plane in MuJoCo, with anisotropic
  Coulomb contact friction, rolled out the same way.

`_mujoco_snake` holds what the two MuJoCo chains share.
"""
