"""The whole float mixer as ONNX: features held to the artifact's input range (Max/Min, when it has one), input
normalisation, o = A u + b, network (or sqrt baseline), output scaling, clamp.

Inputs ``u`` (N, 4) desired wrench [F_z N, M_x, M_y, M_z N m] and ``x`` (N, n_features) physical features (absent
when the model has none); output ``cmd`` (N, n_motors) in the command range. The network is float32; the sqrt
models are float64 (see build_onnx). Checked with onnxruntime against the
float64 reference ``px4mix.models.artifact.forward`` (clip=True).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from px4mix import __version__
from px4mix.errors import ExportError
from px4mix.io import atomic_write_bytes
from px4mix.models.artifact import MixerArtifact, feature_bounds, first_layer_per_motor, forward, mlp_layers

OPSET = 17
MAX_REL_ERR = 1e-5
REL_FLOOR_FRACTION = 0.01  # relative error denominator floor: 1 % of the command range (commands near 0)


class _G:
    def __init__(self, float_dtype=np.float32):
        self.nodes, self.inits, self.k, self.fdt = [], [], 0, float_dtype

    def const(self, name: str, arr) -> str:
        a = np.asarray(arr)
        a = a.astype(np.int64) if a.dtype.kind in "iu" else a.astype(self.fdt)
        self.inits.append(numpy_helper.from_array(a, name))
        return name

    def op(self, op: str, inputs: list[str], **attrs) -> str:
        self.k += 1
        out = f"{op.lower()}_{self.k}"
        self.nodes.append(helper.make_node(op, inputs, [out], name=out, **attrs))
        return out


def build_onnx(art: MixerArtifact) -> onnx.ModelProto:
    nm, w, out = art.meta["normalisation"], art.weights, art.meta["output"]
    n, nx = art.n_motors, len(art.features)
    # sqrt models are float64 end to end (inputs too): d sqrt(s) = ds / (2 sqrt(s)) amplifies even the float32
    # rounding of the inputs past the 1e-5 check near a zero argument (idle motors); the network is float32.
    wide = art.kind != "nn"
    g = _G(np.float64 if wide else np.float32)
    u_in, x_in = "u", "x"
    u_n = g.op("Div", [g.op("Sub", [u_in, g.const("wrench_mean", nm["wrench_mean"])]),
                       g.const("wrench_std", nm["wrench_std"])])
    x_n = None
    bounds = feature_bounds(art) if nx else None
    if bounds is not None and np.isfinite(bounds[0]).any():  # features held before the network (feature_bounds;
        # a feature not held has -inf / inf)
        x_in = g.op("Min", [g.op("Max", [x_in, g.const("feature_lo", bounds[0])]), g.const("feature_hi", bounds[1])])
    if nx:
        x_n = g.op("Div", [g.op("Sub", [x_in, g.const("feature_mean", nm["feature_mean"])]),
                           g.const("feature_std", nm["feature_std"])])
    if art.kind == "nn":
        if art.meta.get("activation", "relu") != "relu":
            raise ExportError(f"activation {art.meta.get('activation')!r} not supported (relu only)")
        o = g.op("Add", [g.op("MatMul", [u_n, g.const("A_T", w["A"].T)]), g.const("b", w["b"])])
        z = g.op("Reshape", [o, g.const("shape_col", [-1, 1])])
        if nx and not art.motor_inputs:
            xr = g.op("Expand", [g.op("Unsqueeze", [x_n, g.const("ax1", [1])]), g.const("shape_rep", [1, n, 1])])
            xr = g.op("Reshape", [xr, g.const("shape_feat", [-1, nx])])
            z = g.op("Concat", [z, xr], axis=1)
        layers = mlp_layers(art)
        if art.motor_inputs:
            # per-motor inputs folded into per-motor state weights (artifact.first_layer_per_motor):
            # pre[s, i, :] = W1o o[s, i] + Wx[i] x_n[s] + b[i], rows (sample, motor) as the Gemm path below
            W1o, Wx, bm = first_layer_per_motor(art)
            H = W1o.shape[0]
            hx = g.op("MatMul", [x_n, g.const("W1x_motors_T", Wx.transpose(2, 0, 1).reshape(nx, n * H))])
            hx = g.op("Reshape", [g.op("Add", [hx, g.const("b1_motors", bm.reshape(-1))]), g.const("shape_h1", [-1, H])])
            z = g.op("Add", [g.op("Mul", [z, g.const("W1o", W1o[None, :])]), hx])
            z = g.op("Relu", [z])
            layers = layers[1:]
            first = 2
        else:
            first = 1
        for i, (W, b) in enumerate(layers):
            z = g.op("Gemm", [z, g.const(f"W{i + first}", W), g.const(f"b{i + first}", b)], transB=1)
            if i < len(layers) - 1:
                z = g.op("Relu", [z])
        raw = g.op("Reshape", [z, g.const("shape_out", [-1, n])])
    elif art.kind in ("baseline", "baseline_subset", "baseline_features"):
        s = g.op("Add", [g.op("MatMul", [u_n, g.const("A_T", w["A"].T)]), g.const("k1", w["k1"])])
        fm = art.meta.get("feature_map", "none")
        if fm != "none":
            phi = x_n
            if fm == "quadratic":
                iu, ju = np.triu_indices(nx)
                prod = g.op("Mul", [g.op("Gather", [x_n, g.const("iu", iu)], axis=1),
                                    g.op("Gather", [x_n, g.const("ju", ju)], axis=1)])
                phi = g.op("Concat", [x_n, prod], axis=1)
            s = g.op("Add", [s, g.op("MatMul", [phi, g.const("Wf_T", w["Wf"].T)])])
        raw = g.op("Add", [g.op("Sqrt", [g.op("Relu", [s])]), g.const("k0", w["k0"])])
    else:
        raise ExportError(f"model kind {art.kind!r} cannot be exported to ONNX")
    cmd = g.op("Add", [g.op("Mul", [raw, g.const("out_scale", [out.get("scale", 1.0)])]),
                       g.const("out_offset", [out.get("offset", 0.0)])])
    lo, hi = out.get("range", [0.0, 1.0])
    g.nodes.append(helper.make_node("Clip", [cmd, g.const("cmd_lo", np.asarray(lo)), g.const("cmd_hi", np.asarray(hi))],
                                    ["cmd"], name="clip_cmd"))
    io = TensorProto.DOUBLE if wide else TensorProto.FLOAT
    inputs = [helper.make_tensor_value_info("u", io, ["N", 4])]
    if nx:
        inputs.append(helper.make_tensor_value_info("x", io, ["N", nx]))
    graph = helper.make_graph(g.nodes, "px4mix_mixer", inputs, [helper.make_tensor_value_info("cmd", io, ["N", n])],
                              g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="px4mix",
                              producer_version=__version__)
    model.ir_version = min(model.ir_version, 9)
    helper.set_model_props(model, {"model_weights_sha256": art.weights_sha256(), "kind": art.kind,
                                   "features": ",".join(art.features),
                                   "motor_inputs": ",".join(art.motor_inputs), "units_u": "N,N m,N m,N m"})
    onnx.checker.check_model(model)
    return model


def run_onnx(model_bytes: bytes, u: np.ndarray, x: np.ndarray | None) -> np.ndarray:
    import onnxruntime as ort

    sess = ort.InferenceSession(model_bytes, providers=["CPUExecutionProvider"])
    dt = {i.name: (np.float64 if i.type == "tensor(double)" else np.float32) for i in sess.get_inputs()}
    feeds = {"u": np.asarray(u, dtype=dt["u"])}
    if "x" in dt:
        feeds["x"] = np.asarray(x, dtype=dt["x"])
    return sess.run(["cmd"], feeds)[0]


def compare(art: MixerArtifact, model_bytes: bytes, u: np.ndarray, x: np.ndarray | None) -> dict:
    """Max relative error of onnxruntime vs the float64 reference (denominator floored at 1 % of the range)."""
    ref = forward(art, u, x, clip=True)
    got = run_onnx(model_bytes, u, x).astype(np.float64)
    lo, hi = art.meta["output"].get("range", [0.0, 1.0])
    err = np.abs(got - ref)
    rel = err / np.maximum(np.abs(ref), REL_FLOOR_FRACTION * (hi - lo))
    return {"n": int(len(u)), "max_abs_err": float(err.max(initial=0.0)), "max_rel_err": float(rel.max(initial=0.0)),
            "rel_floor": REL_FLOOR_FRACTION * (hi - lo), "limit": MAX_REL_ERR}


def export_onnx(art: MixerArtifact, path: str | Path, check_inputs: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """Write ``path`` atomically; with check inputs, fail (ExportError) above MAX_REL_ERR."""
    data = build_onnx(art).SerializeToString()
    info = {"file": Path(path).name, "opset": OPSET}
    if check_inputs is not None and len(check_inputs[0]):
        info["check"] = compare(art, data, *check_inputs)
        if info["check"]["max_rel_err"] > MAX_REL_ERR:
            raise ExportError(f"ONNX check failed: max relative error {info['check']['max_rel_err']:.3g} > "
                              f"{MAX_REL_ERR:g} against the float reference")
    atomic_write_bytes(path, data)
    return info
