"""The exported inference graph of a policy checkpoint: planning without torch.

Importing torch takes about 2 s and exporting the network at load time another 1.7 s, against a
median DiTree car plan of a few tenths of a second. So every checkpoint that ships (and every one
``ditree-train`` writes) carries its velocity network exported to ONNX beside it, ``NAME.onnx``
next to ``NAME.pt``, and a planner loads that with ONNX Runtime alone.

The graph holds the checkpoint's metadata (robot, model config, normalisation, dataset id) as the
ONNX metadata entry :data:`META_KEY`, with the SHA-256 of the ``.pt`` file it was exported from.
:func:`open_graph` checks that hash against the ``.pt`` beside it: a graph whose weights file has
changed since (retrained, re-shipped) is stale and is not used, so the graph can never run other
weights than the checkpoint's. The metadata goes through the same checks as a loaded checkpoint
(:func:`planners.learning.checkpoint.check_metadata`).

Weights stored as float16 in the ``.pt`` (the shipped ant policy) are stored as float16 in the
graph too, with a cast to float32 in front of the network, so both paths compute with the same
numbers.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .checkpoint import (
    FORMAT,
    FORMAT_VERSION,
    Checkpoint,
    CheckpointError,
    atomic_write,
    check_metadata,
    require_file,
)
from .config import ModelConfig

META_KEY = "ditree"
GRAPH_SUFFIX = ".onnx"
INPUTS = ("x", "t", "map", "cond")
OPSET = 17


def graph_path(checkpoint: str | Path) -> Path:
    """Where the graph of ``checkpoint`` lives: the same name with ``.onnx``."""
    return Path(checkpoint).with_suffix(GRAPH_SUFFIX)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class InferenceGraph:
    """An opened graph: the ONNX Runtime session and the checkpoint's metadata."""

    session: Any
    checkpoint: Checkpoint  # metadata only: ``state_dict`` is None
    path: Path

    def __call__(self, x, t, m, c):
        return run_session(self.session, x, t, m, c)


def run_session(session, x, t, m, c):
    """One velocity evaluation ``v(x, t | map, cond)`` on an ONNX Runtime session of the network."""
    return session.run(None, dict(zip(INPUTS, (x, t, m, c))))[0]


def example_inputs(cfg: ModelConfig) -> tuple:
    """Zero tensors of the network's input shapes at batch 1 (for tracing and export)."""
    import torch

    return (torch.zeros(1, cfg.horizon, cfg.action_dim), torch.zeros(1),
            torch.zeros(1, cfg.map_size, cfg.map_size), torch.zeros(1, cfg.cond_dim))


def export_onnx(model) -> bytes:
    """The velocity network as an ONNX model (dynamic batch), serialised. Needs torch and onnx."""
    import io
    import warnings

    import torch

    buf = io.BytesIO()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(model.eval(), example_inputs(model.cfg), buf, dynamo=False,
                              input_names=list(INPUTS), output_names=["v"],
                              dynamic_axes={k: {0: "batch"} for k in (*INPUTS, "v")}, opset_version=OPSET)
    except Exception as e:  # the exporter raises its own error types when `onnx` is missing
        raise ImportError(f"ONNX export failed ({e}); it needs `pip install onnx`") from e
    return buf.getvalue()


def export_graph(ckpt: Checkpoint, checkpoint_file: str | Path, out: str | Path | None = None) -> Path:
    """Export ``ckpt``'s network (loaded from ``checkpoint_file``) to ONNX beside it.

    Needs torch and onnx (the ``learn`` extra). The graph records the SHA-256 of
    ``checkpoint_file``, so write the checkpoint first. Written atomically.
    """
    import torch

    try:
        import onnx
        from onnx import helper, numpy_helper
    except ImportError as e:
        raise ImportError("exporting the inference graph needs `pip install onnx`") from e
    from .checkpoint import build_model

    checkpoint_file = Path(checkpoint_file)
    out = Path(out) if out is not None else graph_path(checkpoint_file)
    half = any(v.dtype == torch.float16 for v in ckpt.state_dict.values())
    proto = onnx.load_from_string(export_onnx(build_model(ckpt).float()))
    if half:
        _store_initializers_as_float16(proto, helper, numpy_helper)
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "robot": ckpt.robot,
            "model_config": ckpt.model_config.to_dict(), "normalization": ckpt.normalization,
            "dataset_id": ckpt.dataset_id, "training": ckpt.training,
            "weights_sha256": file_sha256(checkpoint_file), "weights_file": checkpoint_file.name}
    del proto.metadata_props[:]
    entry = proto.metadata_props.add()
    entry.key, entry.value = META_KEY, json.dumps(meta, sort_keys=True, default=_plain)
    onnx.checker.check_model(proto)
    data = proto.SerializeToString()
    return atomic_write(out, lambda tmp: Path(tmp).write_bytes(data))


def _plain(obj: Any) -> Any:
    """JSON fallback for numpy scalars and arrays in the training record."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return str(obj)


def _store_initializers_as_float16(proto, helper, numpy_helper) -> None:
    """Float32 initializers -> float16 initializers + a Cast to float32 (the values were float16)."""
    import numpy as np
    from onnx import TensorProto

    graph = proto.graph
    casts, keep = [], []
    for init in graph.initializer:
        if init.data_type != TensorProto.FLOAT:
            keep.append(init)
            continue
        arr = numpy_helper.to_array(init)
        half = numpy_helper.from_array(arr.astype(np.float16), init.name + "__f16")
        keep.append(half)
        casts.append(helper.make_node("Cast", [half.name], [init.name], to=TensorProto.FLOAT,
                                      name=init.name + "__cast"))
    del graph.initializer[:]
    graph.initializer.extend(keep)
    nodes = list(graph.node)
    del graph.node[:]
    graph.node.extend(casts + nodes)


def read_graph_metadata(path: str | Path) -> dict[str, Any]:
    """The metadata stored in a graph file, read with ONNX Runtime (no torch, no onnx)."""
    return _metadata(ort_session(path, 1), path)


def _metadata(session, path) -> dict[str, Any]:
    raw = session.get_modelmeta().custom_metadata_map.get(META_KEY)
    if raw is None:
        raise CheckpointError(f"{path} is an ONNX graph without ditree metadata")
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: unreadable ditree metadata: {e}") from e
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: the ditree metadata is not a JSON object")
    return meta


def ort_session(source: str | Path | bytes, num_threads: int = 1):
    """An ONNX Runtime CPU session on a graph file or serialised model, ``num_threads`` intra-op."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = max(1, int(num_threads))
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    try:
        return ort.InferenceSession(source if isinstance(source, bytes) else str(source), so,
                                    providers=["CPUExecutionProvider"])
    except Exception as e:  # noqa: BLE001  (ORT raises its own exception types)
        what = "the exported network" if isinstance(source, bytes) else source
        raise CheckpointError(f"{what} is not a readable ONNX graph: {type(e).__name__}: "
                              f"{str(e).splitlines()[0][:300] if str(e) else ''}") from e


def open_graph(checkpoint: str | Path, robot: str | None = None,
               num_threads: int = 1) -> tuple[InferenceGraph | None, str]:
    """Open the graph beside ``checkpoint`` if it is there, current and usable.

    Returns ``(graph, "")``, or ``(None, why)`` when it cannot be used: ONNX Runtime is not
    installed, there is no graph, or it was exported from other weights (stale). Errors of the
    checkpoint itself (a wrong robot, bad metadata) raise :class:`CheckpointError`.
    """
    import importlib.util

    checkpoint = require_file(checkpoint)  # the same error as loading the weights, no fallback
    gpath = graph_path(checkpoint)
    if importlib.util.find_spec("onnxruntime") is None:
        return None, "onnxruntime is not installed"
    if not gpath.is_file():
        return None, f"no inference graph {gpath.name} beside it"
    session = ort_session(gpath, num_threads)
    meta = _metadata(session, gpath)
    if meta.get("weights_sha256") != file_sha256(checkpoint):
        return None, f"{gpath.name} was exported from other weights than {checkpoint.name} (stale)"
    cfg: ModelConfig = check_metadata(gpath, meta, robot)
    names = [i.name for i in session.get_inputs()]
    if tuple(names) != INPUTS:
        raise CheckpointError(f"{gpath}: the graph takes inputs {names}, not {list(INPUTS)}")
    ckpt = Checkpoint(robot=meta["robot"], model_config=cfg, normalization=meta["normalization"],
                      state_dict=None, dataset_id=meta.get("dataset_id", ""),
                      training=meta.get("training", {}), path=str(checkpoint))
    return InferenceGraph(session, ckpt, gpath), ""
