"""Self tests of the reference (also collected by pytest through python/tests/test_ref.py).

    python -m oneocc_ref.selftest [-k NAME]     # plain asserts, no pytest needed
"""

from __future__ import annotations

import copy
import math
import sys
import tempfile
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from .config import Config, ConfigError, preset, preset_names
from .export import (Encoders, LiftDecoder, WholeNetwork, _onnx_export, check_onnx, example_inputs, expected_keys,
                     export_lift_decoder_onnx, export_onnx, export_weights, lift_decoder_inputs, load_checkpoint,
                     weights_dict)
from .golden import golden_configs, randomise
from .losses import (class_weights_from_counts, downsample_labels, frustum_ids, total_loss)
from .model import (AMoE3D, OneOcc, ZFoldConv3d, ZFoldDepthwise3d, _ExpertMixture, expert_mixture_chunked, flosp_sample,
                    flosp_sample_grid, grad_energy3d, top2_softmax)
from .tables import Tables

REPO = Path(__file__).resolve().parents[2]
GOLDEN = REPO / "tests" / "data" / "net"


def _variants() -> dict[str, Config]:
    """The presets and the golden configs, plus ablations of the tiny golden config."""
    out = {n: preset(n) for n in preset_names()}
    g = golden_configs()
    for n, d in g.items():
        out["golden-" + n] = Config.from_dict(d)
    base = g["tiny"]
    abl = {
        "polar": dict(grid_type="polar"),
        "cartesian": dict(grid_type="cartesian"),
        "raw-only": dict(projection="raw", raw={"width": 64, "height": 64}),
        "uniform-k2": dict(amoe=dict(base["amoe"], gate="uniform", experts=2)),
        "topk-k1": dict(amoe=dict(base["amoe"], gate="topk", experts=1)),
        "no-aux-sum": dict(aux_heads=False, fusion="sum"),
        "scales-16-4": dict(scales=[16, 4]),
    }
    for n, ch in abl.items():
        d = copy.deepcopy(base)
        d.update(ch)
        out["ablation-" + n] = Config.from_dict(d)
    return out


def _small(**changes) -> Config:
    d = copy.deepcopy(golden_configs()["tiny"])
    d.update(changes)
    return Config.from_dict(d)


# ---------------------------------------------------------------------------------------------

def test_config_strict():
    d = copy.deepcopy(golden_configs()["tiny"])
    d["extra"] = 1
    try:
        Config.from_dict(d)
        raise AssertionError("unknown key accepted")
    except ConfigError:
        pass
    d = copy.deepcopy(golden_configs()["tiny"])
    d["amoe"]["foo"] = 2
    try:
        Config.from_dict(d)
        raise AssertionError("unknown nested key accepted")
    except ConfigError:
        pass
    d = copy.deepcopy(golden_configs()["tiny"])
    del d["gdc"]
    try:
        Config.from_dict(d)
        raise AssertionError("missing key accepted")
    except ConfigError:
        pass
    for n in preset_names():
        preset(n)
    # `exposure` is the one optional key: absent means "fixed"; other values are errors
    d = copy.deepcopy(golden_configs()["tiny"])
    d.pop("exposure", None)
    assert Config.from_dict(d).exposure == "fixed"
    d["exposure"] = "auto"
    assert Config.from_dict(d).exposure == "auto"
    d["exposure"] = "bright"
    try:
        Config.from_dict(d)
        raise AssertionError("exposure 'bright' accepted")
    except ConfigError:
        pass
    # `er.azimuth_deg` (a FoV crop, written by `oneocc predict --fov`) is optional too
    d = copy.deepcopy(golden_configs()["tiny"])
    assert Config.from_dict(d).azimuth_deg == (-180.0, 180.0)
    d["er"]["azimuth_deg"] = [-45.0, 45.0]
    assert Config.from_dict(d).azimuth_deg == (-45.0, 45.0)
    assert "azimuth_deg" in d["er"], "the caller's dict is left as it was"
    for bad in ([45.0, -45.0], [-200.0, 0.0], [0.0], "x"):
        d["er"]["azimuth_deg"] = bad
        try:
            Config.from_dict(d)
            raise AssertionError(f"azimuth_deg {bad!r} accepted")
        except ConfigError:
            pass


def test_state_dict_keys():
    for name, cfg in _variants().items():
        net = OneOcc(cfg)
        got, want = set(weights_dict(net)), set(expected_keys(cfg))
        assert got == want, f"{name}: extra {sorted(got - want)[:6]} missing {sorted(want - got)[:6]}"
        assert len(want) == len(expected_keys(cfg)), f"{name}: duplicate keys"
    # spot checks of docs/network.md section 3
    keys = set(weights_dict(OneOcc(preset("tiny"))))
    for k in ["encoders.er.stem.conv.weight", "encoders.er.blocks.0.dw.bn.running_mean", "gdc.er.0.weight",
              "lift.er.cart.0.weight", "p2c.0.align.weight", "decoder3d.enc.0.dw.weight",
              "decoder3d.amoe.0.experts.3.fc2.bias", "decoder3d.head.weight", "decoder3d.aux.1.weight",
              "encoders.er.heads.2.norm.weight", "encoders.er.decoder.1.bn.running_var"]:
        assert k in keys, k
    # table buffers are not persistent
    cfg = _small()
    net = OneOcc(cfg, Tables.synthetic(cfg))
    assert set(net.state_dict()) - {k for k in net.state_dict() if k.endswith("num_batches_tracked")} == \
        set(expected_keys(cfg))


def test_flosp_matches_grid_sample():
    g = torch.Generator().manual_seed(0)
    B, C, h, w, N = 2, 5, 7, 9, 400
    feat = torch.randn(B, C, h, w, generator=g)
    pos = (torch.rand(N, 2, generator=g) * torch.tensor([w + 3.0, h + 3.0]) - 2.0).float()
    off = torch.randn(B, 2, generator=g)
    mask = torch.ones(N)
    got = flosp_sample(feat, pos, off, mask, "bilinear", wrap=False)  # [B, N, C]
    p = pos.unsqueeze(0) + off.unsqueeze(1)
    grid = torch.stack([(2 * (p[..., 0] + 0.5) / w) - 1, (2 * (p[..., 1] + 0.5) / h) - 1], dim=-1)
    ref = F.grid_sample(feat, grid.unsqueeze(1), mode="bilinear", padding_mode="zeros",
                        align_corners=False)[:, :, 0].permute(0, 2, 1)
    assert (got - ref).abs().max() < 1e-5, float((got - ref).abs().max())
    # masked voxels are zero
    mask[::3] = 0
    got = flosp_sample(feat, pos, off, mask, "bilinear", wrap=False)
    assert torch.all(got[:, ::3] == 0)
    assert (got[:, 1::3] - ref[:, 1::3]).abs().max() < 1e-5
    # nearest: floor(p + 0.5) (grid_sample rounds halves to even; compare off the halves)
    got = flosp_sample(feat, pos, off, torch.ones(N), "nearest", wrap=False)
    ref = F.grid_sample(feat, grid.unsqueeze(1), mode="nearest", padding_mode="zeros",
                        align_corners=False)[:, :, 0].permute(0, 2, 1)
    frac = torch.remainder(p, 1.0)
    away = ((frac - 0.5).abs() > 1e-3).all(-1)
    assert (got - ref)[away].abs().max() < 1e-6


def test_flosp_wrap_by_hand():
    h, w = 2, 4
    feat = torch.arange(h * w, dtype=torch.float32).view(1, 1, h, w) + 1.0  # value = y*4 + x + 1
    # x = -0.25: taps x=-1 (wraps to 3, weight 0.25) and x=0 (0.75), row 0 (y = 0 exactly)
    # x = 3.5, y = 0.5: taps x=3 / x=4->0, rows 0 / 1, all 0.25
    # x = 1.0, y = -0.5: row -1 reads 0 (weight .5), row 0 value 2 (weight .5)
    pos = torch.tensor([[-0.25, 0.0], [3.5, 0.5], [1.0, -0.5]], dtype=torch.float32)
    got = flosp_sample(feat, pos, None, torch.ones(3), "bilinear", wrap=True)[0, :, 0]
    want = torch.tensor([0.25 * 4 + 0.75 * 1, 0.25 * (4 + 1 + 8 + 5), 0.5 * 2])
    assert torch.allclose(got, want), (got, want)
    got = flosp_sample(feat, pos, None, torch.ones(3), "bilinear", wrap=False)[0, :, 0]
    want = torch.tensor([0.75 * 1, 0.25 * (4 + 8), 0.5 * 2])
    assert torch.allclose(got, want), (got, want)
    # nearest: floor(p + 0.5): (-0.25, 0) -> (0, 0); (3.5, 0.5) -> (4 -> 0, 1); (1, -0.5) -> (1, 0)
    got = flosp_sample(feat, pos, None, torch.ones(3), "nearest", wrap=True)[0, :, 0]
    assert torch.equal(got, torch.tensor([1.0, 5.0, 2.0])), got
    got = flosp_sample(feat, pos, None, torch.ones(3), "nearest", wrap=False)[0, :, 0]
    assert torch.equal(got, torch.tensor([1.0, 0.0, 2.0])), got
    # the largest f32 below 0.5: floor(p + 0.5) in exact arithmetic is 0 (f32 p + 0.5 rounds to 1)
    p = torch.tensor([[0.49999997, 0.0]], dtype=torch.float32)
    assert float(p[0, 0]) < 0.5
    got = flosp_sample(feat, p, None, torch.ones(1), "nearest", wrap=False)[0, 0, 0]
    assert float(got) == 1.0, float(got)
    # far wrap: x = -5 - 0.0 -> -5 mod 4 = 3
    got = flosp_sample(feat, torch.tensor([[-5.0, 1.0]]), None, torch.ones(1), "bilinear", wrap=True)[0, 0, 0]
    assert float(got) == 8.0, float(got)


def test_flosp_gradients():
    g = torch.Generator().manual_seed(1)
    feat = torch.randn(2, 3, 5, 6, generator=g, dtype=torch.float64, requires_grad=True)
    pos = (torch.rand(20, 2, generator=g, dtype=torch.float64) * 6 - 0.5)
    off = (torch.randn(2, 2, generator=g, dtype=torch.float64) * 0.3).requires_grad_(True)
    mask = (torch.rand(20, generator=g) < 0.8).double()
    for wrap in (False, True):
        fn = lambda f, o: flosp_sample(f, pos, o, mask, "bilinear", wrap)  # noqa: E731
        assert torch.autograd.gradcheck(fn, (feat, off), eps=1e-6, atol=1e-5)


def test_training_flosp_is_the_definition():
    """The training kernel (`flosp_sample_grid`) against the gathers, values and gradients in
    f64, with taps off every edge, far wraps, an offset and a mask."""
    g = torch.Generator().manual_seed(2)
    B, C, h, w, N = 2, 4, 6, 9, 500
    feat = torch.randn(B, C, h, w, generator=g, dtype=torch.float64, requires_grad=True)
    pos = torch.rand(N, 2, generator=g, dtype=torch.float64) * torch.tensor([3.0 * w, h + 3.0]) \
        - torch.tensor([w, 1.5])
    pos[:4] = torch.tensor([[-1.0, 0.0], [w - 1.0, h - 1.0], [w - 0.5, -1.0], [2.0 * w, 2.5]], dtype=torch.float64)
    off = (torch.randn(B, 2, generator=g, dtype=torch.float64) * 0.7).requires_grad_(True)
    mask = (torch.rand(N, generator=g) < 0.8).double()
    for wrap in (False, True):
        want = flosp_sample(feat, pos, off, mask, "bilinear", wrap)
        got = flosp_sample_grid(feat, pos, off, mask, wrap)
        assert (got - want).abs().max() < 1e-12, (wrap, float((got - want).abs().max()))
        wf, wo = torch.autograd.grad((want * want).sum(), (feat, off))
        gf, go = torch.autograd.grad((got * got).sum(), (feat, off))
        assert (gf - wf).abs().max() < 1e-11 and (go - wo).abs().max() < 1e-9, (wrap, (go - wo).abs().max())
        assert torch.all(got[:, mask == 0] == 0)


def test_zfold_depthwise_is_the_depthwise_conv3d():
    """`ZFoldDepthwise3d` in training (the Z-folded grouped Conv2d) against `F.conv3d` with
    `groups = C`: values and gradients in f64, strides 1 and 2, odd and even depths, a depth of
    one."""
    g = torch.Generator().manual_seed(4)
    for c, stride, (X, Y, Z) in [(3, 1, (7, 6, 8)), (4, 2, (9, 8, 8)), (2, 2, (5, 7, 5)), (5, 1, (4, 3, 1)), (3, 2, (4, 4, 1))]:
        conv = ZFoldDepthwise3d(c, stride).double().train()
        with torch.no_grad():
            conv.weight.copy_(torch.randn(conv.weight.shape, generator=g, dtype=torch.float64))
        x = torch.randn(2, c, X, Y, Z, generator=g, dtype=torch.float64, requires_grad=True)
        got = conv(x)
        want = F.conv3d(x, conv.weight, stride=stride, padding=1, groups=c)
        assert got.shape == want.shape and (got - want).abs().max() < 1e-12, (c, stride, Z)
        ga = torch.autograd.grad((got * got).sum(), (x, conv.weight))
        gb = torch.autograd.grad((want * want).sum(), (x, conv.weight))
        for a, b in zip(ga, gb):
            assert (a - b).abs().max() < 1e-9 * (1 + b.abs().max()), (c, stride, Z)
        assert torch.equal(conv.eval()(x), want)  # eval runs the plain Conv3d


def test_zfold_conv3d_is_conv3d():
    """`ZFoldConv3d` in training (the Z-folded Conv2d) against `F.conv3d`: values and every
    gradient in f64, for the CBAM and gate shapes and a depth shorter than the kernel."""
    g = torch.Generator().manual_seed(3)
    for cin, cout, k, (X, Y, Z) in [(2, 1, 7, (9, 6, 8)), (1, 4, 3, (5, 7, 4)), (2, 1, 7, (4, 4, 2))]:
        conv = ZFoldConv3d(cin, cout, k).double().train()
        with torch.no_grad():
            conv.weight.copy_(torch.randn(conv.weight.shape, generator=g, dtype=torch.float64))
            conv.bias.copy_(torch.randn(conv.bias.shape, generator=g, dtype=torch.float64))
        x = torch.randn(2, cin, X, Y, Z, generator=g, dtype=torch.float64, requires_grad=True)
        got = conv(x)
        want = F.conv3d(x, conv.weight, conv.bias, padding=k // 2)
        assert got.shape == want.shape and (got - want).abs().max() < 1e-12, (cin, cout, k)
        ga = torch.autograd.grad((got * got).sum(), (x, conv.weight, conv.bias))
        gb = torch.autograd.grad((want * want).sum(), (x, conv.weight, conv.bias))
        for a, b in zip(ga, gb):
            assert (a - b).abs().max() < 1e-9 * (1 + b.abs().max()), (cin, cout, k)
        assert torch.equal(conv.eval()(x), want)  # eval runs the plain Conv3d


def test_chunked_expert_mixture_is_the_definition():
    """The training kernel of the expert mixture (`_ExpertMixture`, chunked, hidden layer
    recomputed in backward) against `AMoE3D.mixture` (expert by expert): values and every
    gradient in f64, with voxel counts below one chunk and across one and two chunk boundaries."""
    g = torch.Generator().manual_seed(4)
    for experts, (X, Y, Z) in [(4, (16, 16, 9)), (1, (3, 5, 2)), (3, (24, 24, 8))]:
        amoe = AMoE3D(5, experts, "gradenergy", 6, 2, 3).double()
        for prm in amoe.parameters():
            with torch.no_grad():
                prm.copy_(torch.randn(prm.shape, generator=g, dtype=torch.float64))
        y = torch.randn(2, 5, X, Y, Z, generator=g, dtype=torch.float64, requires_grad=True)
        alpha = torch.softmax(torch.randn(2, experts, X, Y, Z, generator=g, dtype=torch.float64), 1)
        alpha.requires_grad_(True)
        want = amoe.mixture(y, alpha)
        got = expert_mixture_chunked(y, alpha, amoe.experts)
        assert got.shape == want.shape and (got - want).abs().max() < 1e-12, experts
        wrt = (y, alpha, *amoe.experts.parameters())
        ga = torch.autograd.grad((got * got).sum(), wrt)
        gb = torch.autograd.grad((want * want).sum(), wrt)
        for a, b in zip(ga, gb):
            assert (a - b).abs().max() < 1e-10 * (1 + b.abs().max()), experts
    assert X * Y * Z > 2 * _ExpertMixture.CHUNK  # the last shape crosses chunk boundaries


def test_gdc_zero_init_is_identity():
    cfg = _small()
    t = Tables.synthetic(cfg, seed=3)
    torch.manual_seed(0)
    net = OneOcc(cfg, t).eval()
    for lst in net.gdc.values():
        for lin in lst:
            assert torch.count_nonzero(lin.weight) == 0 and torch.count_nonzero(lin.bias) == 0
    x = torch.randn(2, 3, 64, 128)
    with torch.no_grad():
        feats = net.encode({"er": x})
        offs = net.gdc_offsets(feats)
        assert all(torch.count_nonzero(o) == 0 for o in offs["er"])
        for g in cfg.grids:
            a = net.lift_volume("er", g, 0, feats["er"], offs["er"])
            b = net.lift_volume("er", g, 0, feats["er"], [None] * len(cfg.scales))
            assert torch.equal(a, b)


def test_batch_matches_single():
    cfg = _small()
    t = Tables.synthetic(cfg, seed=4)
    torch.manual_seed(0)
    net = OneOcc(cfg, t)
    g = torch.Generator().manual_seed(5)
    x = torch.randn(2, 3, 64, 128, generator=g)
    randomise(net, {"er": x}, seed=7)
    with torch.no_grad():
        both = net(x, trace=True)
        one = net(x[1:2], trace=True)
        first = net(x[0:1])
    assert (both["logits"][1:2] - one["logits"]).abs().max() < 1e-4
    assert (both["logits"][0:1] - first["logits"]).abs().max() < 1e-4
    # GDC offsets per frame
    offs = net.gdc_offsets(net.encode({"er": x}))["er"][0]
    assert (offs[0] - offs[1]).abs().max() > 1e-3


def test_top2_and_grad_energy():
    l = torch.tensor([1.0, 3.0, 3.0, 3.0]).view(1, 4, 1, 1, 1)
    a = top2_softmax(l).view(-1)
    assert torch.allclose(a, torch.tensor([0.0, 0.5, 0.5, 0.0])), a
    l = torch.tensor([2.0, 0.0, 5.0, 1.0]).view(1, 4, 1, 1, 1)
    a = top2_softmax(l).view(-1)
    e = torch.softmax(torch.tensor([2.0, 5.0]), 0)
    assert torch.allclose(a, torch.tensor([e[0], 0.0, e[1], 0.0])), a
    g = torch.Generator().manual_seed(2)
    y = torch.randn(2, 3, 4, 5, 3, generator=g)
    E = grad_energy3d(y)
    ref = torch.zeros(2, 1, 4, 5, 3)
    X, Y, Z = 4, 5, 3
    for i in range(X):
        for j in range(Y):
            for k in range(Z):
                s = 0
                for (di, dj, dk) in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
                    p = y[:, :, min(i + di, X - 1), min(j + dj, Y - 1), min(k + dk, Z - 1)]
                    m = y[:, :, max(i - di, 0), max(j - dj, 0), max(k - dk, 0)]
                    s = s + ((p - m) / 2) ** 2
                ref[:, 0, i, j, k] = s.mean(1)
    assert (E - ref).abs().max() < 1e-6


def test_polar_gather_outside_gets_align_bias():
    cfg = _small(grid_type="polar")
    t = Tables.synthetic(cfg, seed=6)
    net = OneOcc(cfg, t).eval()
    pol = torch.randn(1, cfg.features, *cfg.polar_dims(0))
    with torch.no_grad():
        L = net.polar_to_cart(0, None, pol)
    j = t.j(0).long()
    out = (j < 0).nonzero().view(-1)
    assert out.numel() > 0
    Lf = L.reshape(1, cfg.features, -1)
    bias = net.p2c[0].align.bias
    assert (Lf[0, :, out] - bias.view(-1, 1)).abs().max() < 1e-6


def test_downsample_labels():
    t = torch.tensor([0, 0, 3, 3, 2, 2, 255, 255], dtype=torch.uint8).view(1, 2, 2, 2)
    assert int(downsample_labels(t)) == 2  # tie 2 vs 3 -> lower class
    t = torch.tensor([0, 255, 255, 255, 255, 255, 255, 255], dtype=torch.uint8).view(1, 2, 2, 2)
    assert int(downsample_labels(t)) == 0
    t = torch.full((1, 2, 2, 2), 255, dtype=torch.uint8)
    assert int(downsample_labels(t)) == 255
    t = torch.tensor([5, 0, 0, 0, 0, 0, 0, 0], dtype=torch.uint8).view(1, 2, 2, 2)
    assert int(downsample_labels(t)) == 5


def test_onnx_matches_torch():
    cfg = _small()
    t = Tables.synthetic(cfg, seed=8)
    torch.manual_seed(0)
    net = OneOcc(cfg, t)
    randomise(net, {"er": torch.randn(2, 3, 64, 128)}, seed=9)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "m.onnx"
        names = export_onnx(net, p)
        diff = check_onnx(WholeNetwork(net), p, example_inputs(net, seed=1), names)
        assert diff < 1e-4, diff
        p = Path(d) / "l.onnx"
        names = export_lift_decoder_onnx(net, p)
        _, maps = lift_decoder_inputs(net, seed=2)
        diff2 = check_onnx(LiftDecoder(net), p, maps, names)
        assert diff2 < 1e-4, diff2
    print(f"  onnx max abs diff: whole {diff:.2e}, lift+decoder {diff2:.2e}")


def test_encoders_then_lift_decoder_is_the_whole_network():
    """The two parts `bench_peer` times on their own compose to the whole network: the 2D
    stage (`Encoders`, exported with one output per feature map) feeds `LiftDecoder`."""
    cfg = _small()
    net = OneOcc(cfg, Tables.synthetic(cfg, seed=8))
    randomise(net, {"er": torch.randn(2, 3, 64, 128)}, seed=9)
    net.eval()
    images = example_inputs(net, seed=1)
    with torch.no_grad():
        maps = Encoders(net)(*images)
        names, shapes = lift_decoder_inputs(net)
        assert [m.shape for m in maps] == [m.shape for m in shapes], names
        assert torch.equal(LiftDecoder(net)(*maps), WholeNetwork(net)(*images))
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "enc.onnx"
            _onnx_export(Encoders(net), images, list(cfg.views), p, outputs=names)
            import onnxruntime as ort
            got = ort.InferenceSession(str(p), providers=["CPUExecutionProvider"]).run(
                None, {v: x.numpy() for v, x in zip(cfg.views, images)})
    diff = max(float((torch.from_numpy(g) - m).abs().max()) for g, m in zip(got, maps))
    assert diff < 1e-4, diff


def test_weights_round_trip():
    cfg = _small(projection="dual", raw={"width": 64, "height": 64})
    net = OneOcc(cfg)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "w.safetensors"
        export_weights(net, p)
        from safetensors import safe_open

        with safe_open(str(p), "pt") as f:
            assert Config.from_json(f.metadata()["config"]).raw == cfg.raw
            assert set(f.keys()) == set(expected_keys(cfg))
            assert all(f.get_tensor(k).dtype == torch.float32 for k in f.keys())
        net2 = OneOcc(cfg)
        load_checkpoint(net2, p)
        for k, v in net.state_dict().items():
            assert torch.equal(v, net2.state_dict()[k]), k


# MonoScene monoscene/loss/ssc_loss.py, transcribed (reference for the test below)
def _ms_sem(pred, ssc_target):
    pred = F.softmax(pred, dim=1); loss = 0; count = 0; mask = ssc_target != 255; n_classes = pred.shape[1]
    for i in range(0, n_classes):
        p = pred[:, i]; target_ori = ssc_target; p = p[mask]; target = ssc_target[mask]
        completion_target = torch.ones_like(target); completion_target[target != i] = 0
        if torch.sum(completion_target) > 0:
            count += 1.0; nominator = torch.sum(p * completion_target); loss_class = 0
            if torch.sum(p) > 0:
                precision = nominator / (torch.sum(p)); loss_class += F.binary_cross_entropy(precision, torch.ones_like(precision))
            if torch.sum(completion_target) > 0:
                recall = nominator / (torch.sum(completion_target)); loss_class += F.binary_cross_entropy(recall, torch.ones_like(recall))
            if torch.sum(1 - completion_target) > 0:
                specificity = torch.sum((1 - p) * (1 - completion_target)) / (torch.sum(1 - completion_target))
                loss_class += F.binary_cross_entropy(specificity, torch.ones_like(specificity))
            loss += loss_class
    return loss / count
def _ms_geo(pred, ssc_target):
    pred = F.softmax(pred, dim=1); empty_probs = pred[:, 0]; nonempty_probs = 1 - empty_probs
    mask = ssc_target != 255; nonempty_target = ssc_target != 0; nonempty_target = nonempty_target[mask].float()
    nonempty_probs = nonempty_probs[mask]; empty_probs = empty_probs[mask]
    intersection = (nonempty_target * nonempty_probs).sum(); precision = intersection / nonempty_probs.sum()
    recall = intersection / nonempty_target.sum(); spec = ((1 - nonempty_target) * (empty_probs)).sum() / (1 - nonempty_target).sum()
    return (F.binary_cross_entropy(precision, torch.ones_like(precision)) + F.binary_cross_entropy(recall, torch.ones_like(recall)) + F.binary_cross_entropy(spec, torch.ones_like(spec)))

def test_losses_match_monoscene():
    """The vectorised sem_scal / geo_scal equal a literal transcription of MonoScene's."""
    from .losses import geo_scal_loss, sem_scal_loss

    g = torch.Generator().manual_seed(0)
    for _ in range(5):
        lg = torch.randn(2, 7, 8, 8, 4, generator=g, dtype=torch.float64) * 2
        tg = torch.randint(0, 7, (2, 8, 8, 4), generator=g)
        tg[tg == 3] = 255
        tg[:, :2] = 0
        assert abs(float(sem_scal_loss(lg, tg) - _ms_sem(lg, tg))) < 1e-12
        assert abs(float(geo_scal_loss(lg, tg) - _ms_geo(lg, tg))) < 1e-12


def test_losses_overfit():
    cfg = _small()
    t = Tables.synthetic(cfg, seed=10)
    torch.manual_seed(0)
    net = OneOcc(cfg, t).train()
    g = torch.Generator().manual_seed(11)
    x = torch.randn(1, 3, 64, 128, generator=g)
    X, Y, Z = cfg.cart_dims(0)
    target = torch.randint(0, cfg.n_classes, (1, X, Y, Z), generator=g).to(torch.uint8)
    target[:, :4] = 255
    target[:, 4:10] = 0
    counts = torch.bincount(target[target != 255].long(), minlength=cfg.n_classes)
    w = class_weights_from_counts(counts * 100)
    ids = frustum_ids(t, cfg)
    assert ids.max() < 32 and (ids >= 0).any()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for step in range(10):
        out = net(x)
        loss, parts = total_loss(out, target, w, t, cfg)
        assert torch.isfinite(loss) and all(torch.isfinite(v) for v in parts.values()), parts
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    print("  losses: " + " ".join(f"{v:.3f}" for v in losses))
    assert losses[-1] < 0.9 * losses[0], losses
    assert min(losses[5:]) < min(losses[:5])


def test_golden_reproduces():
    """The committed goldens are what this code computes (regression), when present."""
    if not GOLDEN.exists():
        print("  (no golden tensors yet)")
        return
    from .golden import retrace, stage_error

    for d in sorted(p for p in GOLDEN.iterdir() if (p / "golden.safetensors").exists()):
        gold, _, st = retrace(d)
        assert set(st) == set(gold), (d.name, set(st) ^ set(gold))
        for k, v in gold.items():
            if k == "labels":
                assert (st[k] == v).float().mean() == 1.0, (d.name, k)
                continue
            rel = stage_error(st[k], v)
            assert rel <= 1e-5, (d.name, k, rel)


def test_golden_extend_adds_only_the_new_stages():
    """`golden --extend` on a copy of a golden without its `in_proj` stages writes them back
    as the committed ones (bit for bit on one machine, within 1e-6 across), leaves the others,
    and refuses a golden whose committed stage no longer comes out."""
    import shutil

    from safetensors.torch import load_file, save_file

    from .golden import extend

    src = GOLDEN / "tiny"
    if not (src / "golden.safetensors").exists():
        print("  (no golden tensors yet)")
        return
    committed = load_file(str(src / "golden.safetensors"))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "tiny"
        shutil.copytree(src, d)
        less = {k: v for k, v in committed.items() if not k.startswith("in_proj.")}
        assert len(less) == len(committed) - 3
        save_file(less, str(d / "golden.safetensors"), metadata={"model": "tiny"})
        assert extend(d) == ["in_proj.0", "in_proj.1", "in_proj.2"]
        back = load_file(str(d / "golden.safetensors"))
        assert set(back) == set(committed)
        for k, v in less.items():
            assert torch.equal(back[k], v), k
        for k in ("in_proj.0", "in_proj.1", "in_proj.2"):
            rel = float((back[k] - committed[k]).abs().max() / committed[k].abs().max())
            assert rel <= 1e-6, (k, rel)
        assert extend(d) == []
        less["dec.0"] = less["dec.0"] * 1.001
        save_file(less, str(d / "golden.safetensors"))
        try:
            extend(d)
        except RuntimeError as e:
            assert "dec.0" in str(e), e
        else:
            raise AssertionError("extend took a golden whose dec.0 the reference no longer makes")


TESTS = [v for k, v in sorted(globals().items()) if k.startswith("test_") and callable(v)]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    sel = argv[argv.index("-k") + 1] if "-k" in argv else None
    torch.set_num_threads(min(2, torch.get_num_threads()))
    failed = 0
    for t in TESTS:
        if sel and sel not in t.__name__:
            continue
        t0 = time.time()
        try:
            t()
            print(f"ok   {t.__name__} ({time.time() - t0:.1f} s)", flush=True)
        except Exception as e:  # noqa: BLE001
            failed += 1
            import traceback

            traceback.print_exc()
            print(f"FAIL {t.__name__}: {e!r}", flush=True)
    print("all passed" if not failed else f"{failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
