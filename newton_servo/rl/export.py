"""The trained policy as ONNX and TorchScript files, each written atomically and carrying no machine path.

Both files compute the actor's deterministic action from the 12D (or the variant's) observation, the observation
normaliser included: `actions = policy(obs)`, obs (N, num_obs) float32 -> actions (N, 4). The exporters record where
their sources live (torch.onnx a stack trace per node, TorchScript a `.debug_pkl` per module); those records are
left out, so that a file says nothing of the machine it was made on.
"""

from __future__ import annotations

import inspect
import io
import logging
import pathlib
import zipfile

import onnx
import torch

from newton_servo.runio import atomic_write_bytes, load_checkpoint

ONNX_OPSET = 18
"""rsl-rl's opset (`OnPolicyRunner.export_policy_to_onnx`)."""


def export_policy(runner, run_dir, checkpoint=None) -> None:
    """The policy of `runner` as `policy.onnx` and `policy.pt` (TorchScript) in `run_dir`: its final one, or the
    actor of `checkpoint` (a selected policy, `newton_servo.rl.selection`) in the same model."""
    actor = runner.alg.get_policy()
    if checkpoint is None:
        export_actor(actor, run_dir)
        return
    final = {k: v.clone() for k, v in actor.state_dict().items()}
    actor.load_state_dict(load_checkpoint(checkpoint, map_location=runner.device)["actor_state_dict"])
    try:
        export_actor(actor, run_dir)
    finally:
        actor.load_state_dict(final)  # the runner keeps its final policy


def export_actor(actor, run_dir) -> None:
    """`actor` (rsl-rl's `MLPModel`, from a runner or a checkpoint's `PolicyAgent`) as `policy.onnx` and
    `policy.pt` in `run_dir`."""
    run_dir = pathlib.Path(run_dir)
    atomic_write_bytes(run_dir / "policy.pt", torchscript_bytes(actor))
    atomic_write_bytes(run_dir / "policy.onnx", onnx_bytes(actor))


def torchscript_bytes(actor) -> bytes:
    """rsl-rl's TorchScript export (`as_jit`, scripted) as the bytes of a `torch.jit.load`-able archive without its
    `.debug_pkl` records (source files and lines of the exporting machine; `torch.jit.load` does without them)."""
    scripted = torch.jit.script(actor.as_jit().to("cpu"))
    buf = io.BytesIO()  # a file-like target also names the archive's folder 'archive', not after a temporary file
    torch.jit.save(scripted, buf)
    out = io.BytesIO()
    with zipfile.ZipFile(buf) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            if not info.filename.endswith(".debug_pkl"):
                kept = zipfile.ZipInfo(info.filename, info.date_time)
                kept.compress_type = info.compress_type
                dst.writestr(kept, src.read(info))
    return out.getvalue()


def onnx_bytes(actor) -> bytes:
    """rsl-rl's ONNX export (`as_onnx`, input 'obs', output 'actions', opset 18; a recurrent actor's also takes and
    returns its hidden state) as one self-contained file, with a free batch dimension (rsl-rl's is fixed at 1) and without the exporter's doc strings and metadata (stack traces
    with source paths, module names)."""
    model = actor.as_onnx(verbose=False).to("cpu").eval()
    registry = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registry.level
    registry.setLevel(logging.ERROR)  # its 'torchvision is not installed' lines concern ops a policy has none of
    dummy = model.get_dummy_inputs()
    try:
        program = torch.onnx.export(
            model, dummy, None, dynamo=True, opset_version=ONNX_OPSET, verbose=False,
            input_names=model.input_names, output_names=model.output_names,
            dynamic_shapes=_dynamic_batch(model, dummy, actor.is_recurrent),
        )
    finally:
        registry.setLevel(level)
    proto = program.model_proto  # the weights inline
    _strip(proto)
    for fn in proto.functions:
        _strip(fn)
        for node in fn.node:
            _strip_node(node)
    _strip_graph(proto.graph)
    onnx.checker.check_model(proto)
    return proto.SerializeToString()


def _dynamic_batch(model, inputs: tuple, recurrent: bool) -> tuple:
    """A free batch dimension for each of the dummy `inputs`, laid out as `model.forward`'s parameters (a pixel
    policy's images come as its *args): the first of the observation and of the images, the second of a recurrent
    actor's hidden state (layers, batch, size)."""
    batch = torch.export.Dim("batch")
    spec = [{1 if recurrent and i > 0 else 0: batch} for i in range(len(inputs))]
    params = list(inspect.signature(model.forward).parameters.values())
    if params and params[-1].kind is inspect.Parameter.VAR_POSITIONAL:
        fixed = len(params) - 1
        return (*spec[:fixed], tuple(spec[fixed:]))
    return tuple(spec)


def _strip_graph(graph) -> None:
    _strip(graph)
    for part in (graph.input, graph.output, graph.value_info, graph.initializer, graph.sparse_initializer):
        for item in part:
            _strip(item)
    for node in graph.node:
        _strip_node(node)


def _strip_node(node) -> None:
    _strip(node)
    for attr in node.attribute:
        _strip(attr)
        for sub in [attr.g] * attr.HasField("g") + list(attr.graphs):  # If / Loop / Scan bodies
            _strip_graph(sub)


def _strip(message) -> None:
    """Clear the `doc_string` and the `metadata_props` of an ONNX message, where it has them."""
    fields = message.DESCRIPTOR.fields_by_name
    if "doc_string" in fields:
        message.doc_string = ""
    if "metadata_props" in fields:
        del message.metadata_props[:]
