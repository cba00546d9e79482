"""What one communication step of each of this project's FMUs costs in Python, and how much of it is the model.

``python benchmarks/slave_step.py [--steps 20000] [--repeat 5]`` makes each FMU's slave in this process
(the class its FMU instantiates, with its port block shared as the launcher shares it), initializes it
with its default parameters and its inputs at their start values, then times, per step, for the FMUs of
``orchestrate bench``'s loop:

* ``do_step``: for an FMU whose inputs that loop sets, the inputs marked set in the port block (as the
  launcher marks them after the master's ``fmi2SetReal``), then the slave's ``do_step``: it takes the
  inputs, steps the core, checks the outputs and publishes them in the block; everything an
  ``fmi2DoStep`` runs in Python;
* ``core``: the core's ``step`` alone, on a second instance (the model's own arithmetic).

``do_step - core`` is the slave's bookkeeping per FMU step; the launcher's own part of an ``fmi2DoStep``
(taking the GIL, the call from C, the status) comes on top and is not counted here. The best of
``--repeat`` timings is kept (the least disturbed by the machine's load).
"""
from __future__ import annotations

import argparse
import timeit

H = 0.0004


def bench_loop() -> dict[str, bool]:
    """The FMUs of the bench loop (model name -> whether the loop sets inputs of it)."""
    from orchestrate import bench, scenario
    from orchestrate.cosim import build_plan

    prep = scenario.prepare(scenario.load(bench.default_scenario()), scenario.RunOptions(stop_time=0.01))
    plan = build_plan(prep.system, prep.run_config(backend="core"), prep.parameters)
    return {plan.components[n].model_name: bool(plan.bindings[n].inputs) for n in plan.order}


def measure(name: str, steps: int, repeat: int, inputs_set: bool = True) -> tuple[float, float]:
    """(do_step, core.step) of FMU ``name`` in µs per step; ``inputs_set``: its inputs are set every step."""
    from fmus.fmi.ports import PENDING, flags_offset
    from fmus.fmi.slave import BlockSlave
    from fmus.registry import core_class

    cls = type(name, (BlockSlave,), {"CORE": core_class(name)})
    slaves = [cls(instance_name=f"{name}{i}") for i in range(2)]
    blocks = []
    for s in slaves:
        blocks.append(s.port_block())
        s.setup_experiment(0.0, None, None)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
    slave, alone = slaves
    core, k = alone.core, [0, 0]
    # the pending flag of the block the launcher holds, as ports.c finds it; for an FMU whose inputs are
    # not set, untouched (a byte of its own stands in)
    n_ports = len(cls.CORE.INPUTS) + len(cls.CORE.OUTPUTS)
    view, pending = (memoryview(blocks[0]), flags_offset(n_ports) + PENDING) if inputs_set else \
        (memoryview(bytearray(1)), 0)

    def fmi_step():
        view[pending] = 1
        slave.do_step(k[0] * H, H)
        k[0] += 1

    def core_step():
        core.step(k[1] * H, H)
        k[1] += 1

    best = [min(timeit.repeat(f, number=steps, repeat=repeat)) / steps * 1e6 for f in (fmi_step, core_step)]
    return best[0], best[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print("| FMU | do_step µs | core.step µs | slave's own µs |\n|---|---:|---:|---:|")
    total = [0.0, 0.0]
    for name, inputs_set in bench_loop().items():
        fmi, core = measure(name, args.steps, args.repeat, inputs_set)
        total = [total[0] + fmi, total[1] + core]
        print(f"| {name} | {fmi:.2f} | {core:.2f} | {fmi - core:.2f} |")
    print(f"| all four | {total[0]:.2f} | {total[1]:.2f} | {total[0] - total[1]:.2f} |")


if __name__ == "__main__":
    main()
