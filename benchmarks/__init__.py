"""jaxsnake's benchmarks: one module per question, each run from the repository root as
`python -m benchmarks.<name>` (`benchmarks/README.md` lists them). They share the timing
harness and the atomic writes of `benchmarks._util`, the workload W of
`benchmarks.workload`, and the baselines of `benchmarks.baselines`. `engine_ab.py` alone
runs as a script, so that `PYTHONPATH` chooses the source tree it times.
"""
