"""The Ray backend: each trial a Ray task that runs the same isolated trial on its node."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from .outcomes import crash_row, finish_trial_safely
from .pool import run_isolated
from .trials import TrialSpec

if TYPE_CHECKING:
    from .runner import BenchConfig, _Progress


def execute_trial(spec: TrialSpec) -> tuple[dict[str, Any], dict[str, bytes]]:
    """Run one isolated trial and finish it here (the body of a Ray task)."""
    box: list[dict] = []
    run_isolated([spec], 1, lambda _s, out: box.append(out))
    return finish_trial_safely(spec, box[0])


def _run_ray(specs: list[TrialSpec], cfg: BenchConfig, on_result: Callable, progress: _Progress) -> None:
    """Send each spec to Ray as a task; ``on_result(row, files, n_pending)`` as each one ends."""
    try:
        import ray
    except ImportError:
        raise RuntimeError("the ray backend needs ray: pip install 'ditree[ray]'") from None
    started_here = False
    if not ray.is_initialized():
        if cfg.address:
            ray.init(address=cfg.address, logging_level="WARNING")
        else:
            ray.init(num_cpus=max(1, cfg.workers), include_dashboard=False, _node_ip_address="127.0.0.1",
                     object_store_memory=200 * 2**20, logging_level="WARNING")
        started_here = True
    try:
        task = ray.remote(num_cpus=1, max_retries=1)(execute_trial)
        refs = {task.remote(spec): spec for spec in specs}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for ref in ready:
                spec = refs.pop(ref)
                try:
                    row, files = ray.get(ref)
                except Exception as exc:  # noqa: BLE001  (a lost node or worker: one trial)
                    row, files = crash_row(spec, f"ray task failed: {type(exc).__name__}: {exc}"[:2000]), {}
                on_result(row, files, len(pending))
            progress.tick(min(len(pending), max(1, cfg.workers)))
    finally:
        for ref in list(refs):
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()


