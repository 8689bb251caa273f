"""Fault injection for the sweep tests, from outside the production code.

A directory on ``PYTHONPATH`` holding this ``sitecustomize`` is imported by every Python
process that starts with that environment, the sweep's run children included (they inherit
the driver's environment).  When ``PLATOON_TEST_FAULT`` is set (``KIND:RUN_ID,...``, KIND in
``abort``, ``hang``, ``fail``, ``exit``), ``platoon.runner.simulate`` is wrapped so that the
run whose attempt directory names ``RUN_ID`` meets that fault at its first step, and
``platoon.batch.worker.run_batch_request`` so that a batch holding that run meets it.
"""

from __future__ import annotations

import os

FAULT_ENV = "PLATOON_TEST_FAULT"
FAULT_KINDS = ("abort", "hang", "fail", "exit")


def _install() -> None:
    spec = os.environ.get(FAULT_ENV, "")
    faults = [item.split(":", 1) for item in spec.split(",") if ":" in item]
    if not faults:
        return
    for kind, _ in faults:
        if kind not in FAULT_KINDS:
            raise ValueError(f"{kind!r} is not a fault; allowed: {', '.join(FAULT_KINDS)}")
    import sys
    import time

    import platoon.runner as runner

    original = runner.simulate

    def simulate(exp, out_dir, *args, hook=None, **kwargs):
        name = os.path.basename(str(out_dir))
        hits = [(k, run_id) for k, run_id in faults if run_id in name]
        if not hits:
            return original(exp, out_dir, *args, hook=hook, **kwargs)
        kind, run_id = hits[0]

        def fault(k, snapshot):
            if hook is not None:
                hook(k, snapshot)
            if k != 0:
                return
            print(f"test fault {kind!r} injected into {run_id}", file=sys.stderr, flush=True)
            if kind == "abort":
                os.abort()
            elif kind == "hang":
                while True:
                    time.sleep(3600)
            elif kind == "exit":
                os._exit(3)
            raise RuntimeError(f"test fault injected into {run_id}")

        return original(exp, out_dir, *args, hook=fault, **kwargs)

    runner.simulate = simulate

    # a batch of the batched ideal plant meets the fault of any run it holds (the sweep
    # then redoes its runs one by one, where the faulty run meets it again)
    import platoon.batch.worker as batch_worker

    run_batch_request = batch_worker.run_batch_request

    def batched(request):
        ids = [p["run_id"] for p in request["batch"]]
        hits = [(k, run_id) for k, run_id in faults if run_id in ids]
        if hits:
            kind, run_id = hits[0]
            print(f"test fault {kind!r} injected into the batch of {run_id}", file=sys.stderr,
                  flush=True)
            if kind == "abort":
                os.abort()
            elif kind == "hang":
                while True:
                    time.sleep(3600)
            elif kind == "exit":
                os._exit(3)
            raise RuntimeError(f"test fault injected into the batch of {run_id}")
        return run_batch_request(request)

    batch_worker.run_batch_request = batched


_install()
