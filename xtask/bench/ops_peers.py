"""Peers of `cargo xtask bench ops`: the same ops as one-op onnxruntime graphs (built with the
`onnx` package, CPU provider, the given thread count) and in PyTorch where it is importable.

Usage: ops_peers.py SPEC.json. SPEC has "threads", "runs" and "cases" (each with "id" and
"kind"). Prints "ID PEER MEDIAN_MS" lines and "note ..." lines. Tensors are NC(D)HW as both
peers want; the work (elements, taps) is the same as the Rust op's channels-last version.
"""

import json
import sys

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper
from timing import median_ms


def rand(rng, *shape):
    return rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)


def graph(nodes, inputs, outputs, inits, opset=18):
    vi = lambda name, arr: helper.make_tensor_value_info(name, TensorProto.FLOAT, list(arr.shape))
    g = helper.make_graph(
        nodes,
        "peer",
        [vi(n, a) for n, a in inputs],
        [helper.make_tensor_value_info(o, TensorProto.FLOAT, None) for o in outputs],
        [numpy_helper.from_array(a, n) for n, a in inits],
    )
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)])
    m.ir_version = 10
    return m


def session(model, threads):
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3
    return ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])


def build(case, rng):
    """(onnx model, feeds, torch closure builder) of one case."""
    k = case["kind"]
    if k in ("dwconv3d", "conv3d", "pointwise3d"):
        d = case["dims"]
        if k == "dwconv3d":
            cin = cout = case["c"]
            groups, kk = cin, case["k"]
        elif k == "conv3d":
            cin, cout, groups, kk = case["cin"], case["cout"], 1, case["k"]
        else:
            cin, cout, groups, kk = case["cin"], case["cout"], 1, 1
        s = case.get("stride", 1)
        x = rand(rng, 1, cin, *d)
        w = rand(rng, cout, cin // groups, kk, kk, kk)
        b = rand(rng, cout)
        pad = kk // 2
        node = helper.make_node("Conv", ["x", "w", "b"], ["y"], group=groups, kernel_shape=[kk] * 3, pads=[pad] * 6, strides=[s] * 3)
        model = graph([node], [("x", x)], ["y"], [("w", w), ("b", b)])

        def torch_fn(torch):
            tx, tw, tb = map(torch.from_numpy, (x, w, b))
            return lambda: torch.nn.functional.conv3d(tx, tw, tb, stride=s, padding=pad, groups=groups)

        return model, {"x": x}, torch_fn
    if k in ("conv2d", "dwconv2d"):
        h, wd = case["hw"]
        if k == "conv2d":
            cin, cout, groups = case["cin"], case["cout"], 1
        else:
            cin = cout = groups = case["c"]
        kk, s = case["k"], case["stride"]
        x = rand(rng, 1, cin, h, wd)
        w = rand(rng, cout, cin // groups, kk, kk)
        b = rand(rng, cout)
        node = helper.make_node("Conv", ["x", "w", "b"], ["y"], group=groups, kernel_shape=[kk] * 2, pads=[kk // 2] * 4, strides=[s] * 2)
        model = graph([node], [("x", x)], ["y"], [("w", w), ("b", b)])

        def torch_fn(torch):
            tx, tw, tb = map(torch.from_numpy, (x, w, b))
            return lambda: torch.nn.functional.conv2d(tx, tw, tb, stride=s, padding=kk // 2, groups=groups)

        return model, {"x": x}, torch_fn
    if k == "gridsample":
        c = case["c"]
        feeds, nodes, inputs, outs, torch_parts = {}, [], [], [], []
        for i, ((h, w), path) in enumerate(zip(case["sizes"], case["positions"])):
            pos = np.load(path)  # index space [N, 2] (x, y), align_corners=False
            n = pos.shape[0]
            grid = np.empty((1, 1, n, 2), np.float32)
            grid[0, 0, :, 0] = (2.0 * pos[:, 0] + 1.0) / w - 1.0
            grid[0, 0, :, 1] = (2.0 * pos[:, 1] + 1.0) / h - 1.0
            f = rand(rng, 1, c, h, w)
            feeds[f"f{i}"], feeds[f"g{i}"] = f, grid
            inputs += [(f"f{i}", f), (f"g{i}", grid)]
            nodes.append(helper.make_node("GridSample", [f"f{i}", f"g{i}"], [f"y{i}"], mode="bilinear", padding_mode="zeros", align_corners=0))
            outs.append(f"y{i}")
            torch_parts.append((f, grid))
        model = graph(nodes, inputs, outs, [])

        def torch_fn(torch):
            ts = [(torch.from_numpy(f), torch.from_numpy(g)) for f, g in torch_parts]
            gs = torch.nn.functional.grid_sample
            return lambda: [gs(f, g, mode="bilinear", padding_mode="zeros", align_corners=False) for f, g in ts]

        return model, feeds, torch_fn
    if k == "groupnorm":
        d, c, g = case["dims"], case["c"], case["groups"]
        x = rand(rng, 1, c, *d)
        scale, bias = rand(rng, c), rand(rng, c)
        # GroupNormalization-21: per-channel scale and bias, as PyTorch's.
        node = helper.make_node("GroupNormalization", ["x", "s", "b"], ["y"], num_groups=g, epsilon=1e-5)
        model = graph([node], [("x", x)], ["y"], [("s", scale), ("b", bias)], opset=21)

        def torch_fn(torch):
            tx, ts, tb = map(torch.from_numpy, (x, scale, bias))
            return lambda: torch.nn.functional.group_norm(tx, g, ts, tb, 1e-5)

        return model, {"x": x}, torch_fn
    if k == "upsample3d":
        d, c = case["dims"], case["c"]
        x = rand(rng, 1, c, *d)
        scales = np.array([1, 1, 2, 2, 2], np.float32)
        node = helper.make_node("Resize", ["x", "", "sc"], ["y"], mode="linear", coordinate_transformation_mode="half_pixel")
        model = graph([node], [("x", x)], ["y"], [("sc", scales)])

        def torch_fn(torch):
            tx = torch.from_numpy(x)
            return lambda: torch.nn.functional.interpolate(tx, scale_factor=2, mode="trilinear", align_corners=False)

        return model, {"x": x}, torch_fn
    if k == "add":
        a, b = rand(rng, case["n"]), rand(rng, case["n"])
        node = helper.make_node("Add", ["a", "b"], ["y"])
        model = graph([node], [("a", a), ("b", b)], ["y"], [])

        def torch_fn(torch):
            ta, tb = torch.from_numpy(a), torch.from_numpy(b)
            return lambda: ta + tb

        return model, {"a": a, "b": b}, torch_fn
    raise ValueError(f"unknown kind {k}")


def main():
    spec = json.load(open(sys.argv[1]))
    threads, runs = spec["threads"], spec["runs"]
    rng = np.random.default_rng(7)
    try:
        import torch

        torch.set_num_threads(threads)
    except ImportError:
        torch = None
        print("note torch is not importable here: PyTorch rows omitted")
    for case in spec["cases"]:
        model, feeds, torch_fn = build(case, rng)
        try:
            sess = session(model, threads)
        except Exception as e:  # an op this onnxruntime lacks: say so, go on
            print(f"note onnxruntime cannot run {case['id']}: {str(e).splitlines()[0][:160]}")
            sess = None
        if sess is not None:
            print(f"{case['id']} onnxruntime {median_ms(lambda: sess.run(None, feeds), runs):.4f}", flush=True)
        if torch is not None:
            fn = torch_fn(torch)
            with torch.inference_mode():
                print(f"{case['id']} torch {median_ms(fn, runs):.4f}", flush=True)


if __name__ == "__main__":
    main()
