"""The Ray backend: each trial a Ray task that runs the same isolated trial on its node.

With ``--address`` the driver joins a running cluster (``ray start --head`` plus ``ray start
--address ...`` on the other nodes). Before any trial is sent, one small task pinned to each alive
node checks that the node can import this ditree and sees every map file and ``.py`` plugin the
trials read, so a node that lacks them is named once instead of failing every trial it gets. Only
the driver writes the results folder (rows, plots and logs come back as task results), so a
killed driver resumes like a local run.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from .outcomes import crash_row, finish_trial_safely
from .pool import run_isolated
from .trials import TrialSpec

if TYPE_CHECKING:
    from .runner import BenchConfig, _Progress

#: Seconds the TCP check of ``--address`` and each node's check task may take.
CONNECT_TIMEOUT_S = 5.0
NODE_CHECK_TIMEOUT_S = 120.0


class RayBackendError(RuntimeError):
    """The Ray cluster cannot be used: unreachable, or a node without what the trials need."""


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of an address like ``10.0.0.1:6379`` or ``ray://head:10001``; None for
    ``auto`` / ``local`` or anything without a port (left to ``ray.init``)."""
    rest = address.removeprefix("ray://")
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def check_address(address: str | None, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Raise :class:`RayBackendError` at once when nobody listens where ``ray.init(address=...)``
    would connect (``ray.init`` alone retries for a minute, then fails with a long traceback).

    Ray replaces a literal loopback host (``127.0.0.1``, ``localhost``) by this machine's outward
    address, so a head bound to loopback only is unreachable under that name; the message says so.
    """
    if not address:
        return
    target = address
    if not address.startswith("ray://"):
        try:  # Ray's own resolution of the address (a private function: skipped where it moved)
            from ray._private.services import canonicalize_bootstrap_address
        except ImportError:
            canonicalize_bootstrap_address = None
        if canonicalize_bootstrap_address is not None:
            try:
                target = canonicalize_bootstrap_address(address) or ""
            except Exception as exc:  # noqa: BLE001  ('auto' without a running cluster, a bad address)
                raise RayBackendError(f"--address {address}: {exc}") from None
    hp = _host_port(target) if target else None
    if hp is None:
        return
    if _answers(hp, timeout_s):
        return
    given = _host_port(address)
    if target != address and given and _answers(given, timeout_s):
        hint = (f"Ray connects to {target} for {address}, since it replaces a loopback address by this "
                f"machine's; a head bound to 127.0.0.1 is reached through a host name that resolves to "
                f"127.0.0.1{_loopback_name_hint(given[1])}")
    else:
        hint = "is the head running? ('ray status' on the head prints its address)"
    raise RayBackendError(f"--address {address}: nothing answers at {hp[0]}:{hp[1]}; {hint}")


def _answers(host_port: tuple[str, int], timeout_s: float) -> bool:
    try:
        socket.create_connection(host_port, timeout=timeout_s).close()
        return True
    except OSError:
        return False


def _loopback_name_hint(port: int) -> str:
    name = socket.gethostname()
    try:
        return f" (here: {name}:{port})" if socket.gethostbyname(name).startswith("127.") else ""
    except OSError:
        return ""


def node_label(hostname: str | None, node_id: str) -> str:
    """The ``host`` column of a trial run by Ray: the machine and the Ray node (several nodes
    can share a machine)."""
    return f"{hostname or '?'} (ray node {node_id[:12]})"


def execute_trial(spec: TrialSpec) -> tuple[dict[str, Any], dict[str, bytes]]:
    """Run one isolated trial and finish it here (the body of a Ray task)."""
    import ray
    box: list[dict] = []
    run_isolated([spec], 1, lambda _s, out: box.append(out))
    row, files = finish_trial_safely(spec, box[0])
    row["host"] = node_label(row.get("host") or socket.gethostname(), ray.get_runtime_context().get_node_id())
    return row, files


def _files_needed(specs: list[TrialSpec]) -> list[str]:
    """Map files (of user and suite scenarios) and ``.py`` plugins that trial processes open."""
    need = {s.scenario.map_path for s in specs if s.scenario is not None and s.scenario.map_path}
    need |= {p for s in specs for p in s.plugins if p.endswith(".py")}
    return sorted(str(p) for p in need)


def check_node(files: list[str]) -> dict[str, Any]:
    """What one node has of what the trials need (the body of a pinned Ray task)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        ditree = version("ditree")
    except PackageNotFoundError:
        ditree = None
    return {"hostname": socket.gethostname(), "ditree": ditree,
            "missing": [f for f in files if not os.path.isfile(f)]}


def _alive_nodes(ray) -> list[dict]:
    return [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) > 0]


def check_nodes(ray, specs: list[TrialSpec]) -> list[dict]:
    """Run :func:`check_node` on every alive node with CPUs; raise :class:`RayBackendError` naming
    the nodes that cannot import ditree or lack files. Returns the nodes' reports."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
    files = _files_needed(specs)
    nodes = _alive_nodes(ray)
    task = ray.remote(num_cpus=0, max_retries=0)(check_node)
    pin = {n["NodeID"]: NodeAffinitySchedulingStrategy(n["NodeID"], soft=False) for n in nodes}
    refs = {nid: task.options(scheduling_strategy=strategy).remote(files) for nid, strategy in pin.items()}
    reports, problems = [], []
    for node in nodes:
        nid, where = node["NodeID"], f"{node.get('NodeManagerAddress')} (ray node {node['NodeID'][:12]})"
        try:
            rep = ray.get(refs[nid], timeout=NODE_CHECK_TIMEOUT_S)
        except Exception as exc:  # noqa: BLE001  (cannot import ditree, or the node is gone)
            problems.append(f"{where}: cannot run ditree there: {type(exc).__name__}: {str(exc)[:500]}")
            continue
        rep["node_id"] = nid
        reports.append(rep)
        if rep["missing"]:
            shown = ", ".join(rep["missing"][:3]) + (f" and {len(rep['missing']) - 3} more"
                                                     if len(rep["missing"]) > 3 else "")
            problems.append(f"{where}: {len(rep['missing'])} file(s) the trials read are missing: {shown}")
    if not nodes:
        problems.append("the cluster has no alive node with CPUs")
    if problems:
        raise RayBackendError("the Ray cluster cannot run these trials:\n  " + "\n  ".join(problems)
                              + "\nevery node needs the same ditree install, suite cache "
                                "($DITREE_SUITE_CACHE) and plugin files (docs/benchmark.md, 'A Ray cluster')")
    return reports


def _connect(ray, cfg: BenchConfig) -> None:
    if cfg.address:
        check_address(cfg.address)
        try:
            ray.init(address=cfg.address, logging_level="WARNING")
        except (ConnectionError, TimeoutError, RuntimeError) as exc:
            raise RayBackendError(f"--address {cfg.address}: cannot join the Ray cluster: {exc}") from None
    else:
        ray.init(num_cpus=max(1, cfg.workers), include_dashboard=False, _node_ip_address="127.0.0.1",
                 object_store_memory=200 * 2**20, logging_level="WARNING")


def _run_ray(specs: list[TrialSpec], cfg: BenchConfig, on_result: Callable, progress: _Progress) -> None:
    """Send each spec to Ray as a task; ``on_result(row, files, n_pending)`` as each one ends."""
    try:
        import ray
    except ImportError:
        raise RayBackendError("the ray backend needs ray: pip install 'ditree[ray]'") from None
    started_here = False
    if not ray.is_initialized():
        _connect(ray, cfg)
        started_here = True
    refs: dict = {}
    try:
        reports = check_nodes(ray, specs) if specs else []
        cpus = int(ray.cluster_resources().get("CPU", 0)) or max(1, cfg.workers)
        hosts = sorted({r["hostname"] for r in reports})
        versions = sorted({str(r["ditree"]) for r in reports})
        if len(versions) > 1:
            progress.write(f"ray: WARNING: the nodes run different ditree versions ({', '.join(versions)})")
        progress.write(f"ray: {len(reports)} node(s) on {len(hosts)} machine(s) ({', '.join(hosts)}), "
                       f"{cpus} CPU(s): up to {cpus} trial(s) at once")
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
                on_result(row, files, min(len(pending), cpus))
            progress.tick(min(len(pending), cpus))
    finally:
        for ref in list(refs):
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()
