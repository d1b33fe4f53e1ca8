"""SIPTraj network: shapes, gradients, masks, invariances and the ablation switches."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import siptraj
from siptraj.data.batch import collate
from siptraj.data.bev_grid import bev_from_frame
from siptraj.data.sample import SceneAgents, se2, target_centric_sample
from siptraj.model.layers import DeformableBEVAttention, MultiHeadAttention, target_to_grid
from siptraj.model.layers.deformable import SharedRows
from siptraj.model.modules.pcar import PCAR
from siptraj.model.modules.pre_encoder import PreEncoder
from siptraj.model.modules.s2a import SceneToAgent
from siptraj.training.losses import siptraj_loss

CPU = siptraj.SIPTrajConfig.preset("cpu")


def _model(cfg, seed=0):
    torch.manual_seed(seed)
    return siptraj.SIPTraj(cfg).eval()


def _all_grads(model, out, batch, cfg):
    siptraj_loss(out, batch, cfg).total.backward()
    return [
        n
        for n, p in model.named_parameters()
        if p.grad is None or not torch.isfinite(p.grad).all() or p.grad.abs().sum() == 0
    ]


def test_paper_preset_forward_backward_on_cpu():
    cfg = siptraj.SIPTrajConfig.preset("paper")
    batch = siptraj.example_batch(cfg, batch_size=1, seed=1)
    assert batch.agent_hist.shape[1] == 32 and tuple(batch.bev.shape[1:]) == (256, 128, 128)
    model = siptraj.SIPTraj(cfg)
    out = model(batch)
    assert out.trajectories.shape == (1, 10, 60, 2)
    assert out.probabilities.shape == (1, 10)
    assert torch.allclose(out.probabilities.sum(-1), torch.ones(1))
    missing = _all_grads(model, out, batch, cfg)
    assert missing == []
    print(f"paper preset parameters: {model.parameter_count():,}")
    assert 5_000_000 < model.parameter_count() < 60_000_000


@pytest.mark.parametrize(
    "variant",
    [
        {},
        {"trajectory_init": "kinematic"},
        {"use_bev": False},
        {"s2a_rel": False, "gsf": False},
        {"a2s": False},
        {"dense_future": False},
    ],
)
def test_cpu_preset_every_parameter_gets_a_gradient(variant):
    cfg = CPU.replace(**variant)
    batch = siptraj.example_batch(cfg, batch_size=3, seed=2)
    model = siptraj.SIPTraj(cfg)
    out = model(batch)
    assert out.trajectories.shape == (3, cfg.decoder.n_modes, cfg.data.future_steps, 2)
    assert torch.isfinite(out.trajectories).all()
    missing = _all_grads(model, out, batch, cfg)
    assert missing == []


def _pad(batch: siptraj.Batch, extra: int, seed: int) -> siptraj.Batch:
    g = torch.Generator().manual_seed(seed)
    fields = {}
    for name in ("agent_hist", "agent_pos", "agent_vel", "agent_heading", "agent_fut"):
        x = getattr(batch, name)
        junk = torch.randn((x.shape[0], extra) + x.shape[2:], generator=g) * 30
        fields[name] = torch.cat([x, junk], 1)
    for name in ("agent_mask", "agent_fut_mask"):
        x = getattr(batch, name)
        fields[name] = torch.cat([x, torch.zeros((x.shape[0], extra) + x.shape[2:], dtype=torch.bool)], 1)
    return dataclasses.replace(batch, **fields)


def test_padded_agents_change_nothing():
    cfg = CPU.replace(max_agents=8)
    batch = siptraj.example_batch(cfg, 3, seed=3)
    model = _model(cfg)
    with torch.no_grad():
        a = model(batch)
        b = model(_pad(batch, 5, seed=4))
    assert torch.allclose(a.trajectories, b.trajectories, atol=1e-5)
    assert torch.allclose(a.probabilities, b.probabilities, atol=1e-6)


def _world_scene(rng, cfg, n=6):
    T = cfg.data.history_steps + cfg.data.future_steps
    t = np.arange(T) * cfg.data.dt_s
    v = rng.uniform(2, 12, n)[:, None] + 0.5 * t
    rate = rng.uniform(-0.1, 0.1, n)[:, None]
    yaw = rng.uniform(-np.pi, np.pi, n)[:, None] + rate * t
    vel = np.stack([v * np.cos(yaw), v * np.sin(yaw)], -1)
    pos = rng.uniform(-20, 20, (n, 1, 2)) + np.cumsum(vel * cfg.data.dt_s, 1)
    # d/dt of v (cos, sin)(yaw) with dv/dt = 0.5 and dyaw/dt = rate
    acc = np.stack([0.5 * np.cos(yaw) - v * rate * np.sin(yaw), 0.5 * np.sin(yaw) + v * rate * np.cos(yaw)], -1)
    H = cfg.data.history_steps
    valid = np.ones((n, T), bool)
    valid[3, :4] = False
    return SceneAgents(
        pos[:, :H],
        vel[:, :H],
        acc[:, :H],
        yaw[:, :H],
        valid[:, :H],
        np.full(n, 4.5),
        np.full(n, 1.9),
        ["vehicle"] * 5 + ["cyclist"],
        ego_index=1,
        future_m=pos[:, H:],
        future_valid=valid[:, H:],
    )


def _transform(scene: SceneAgents, T: np.ndarray) -> SceneAgents:
    R, t = T[:2, :2], T[:2, 2]
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return dataclasses.replace(
        scene,
        position_m=scene.position_m @ R.T + t,
        velocity_mps=scene.velocity_mps @ R.T,
        acceleration_mps2=scene.acceleration_mps2 @ R.T,
        heading_rad=scene.heading_rad + yaw,
        future_m=scene.future_m @ R.T + t,
    )


def test_translating_and_rotating_the_scene_changes_nothing():
    rng = np.random.default_rng(5)
    cfg = CPU
    scene = _world_scene(rng, cfg)
    bev = rng.standard_normal((cfg.data.bev_channels, cfg.data.bev_height, cfg.data.bev_width)).astype(np.float32)
    ego = se2(*scene.position_m[1, -1], scene.heading_rad[1, -1])
    T = se2(153.0, -87.0, 2.1)
    moved = _transform(scene, T)
    samples_a = [
        target_centric_sample(scene, i, cfg.data.dt_s, cfg.data.max_agents, bev, bev_from_frame(cfg.data, ego))
        for i in (0, 2)
    ]
    samples_b = [
        target_centric_sample(moved, i, cfg.data.dt_s, cfg.data.max_agents, bev, bev_from_frame(cfg.data, T @ ego))
        for i in (0, 2)
    ]
    a, b = collate(samples_a), collate(samples_b)
    for name in ("agent_hist", "agent_pos", "agent_vel", "phys", "bev_from_target", "fut"):
        assert torch.allclose(getattr(a, name), getattr(b, name), atol=2e-4), name
    model = _model(cfg)
    with torch.no_grad():
        oa, ob = model(a), model(b)
    assert torch.allclose(oa.trajectories, ob.trajectories, atol=2e-3)
    assert torch.allclose(oa.probabilities, ob.probabilities, atol=1e-4)


def test_a1_pools_the_scene_memory_onto_agents():
    """A1 (s2a_rel off): agents see Z only through its mean, so shuffling the scene tokens (but
    not their reference positions) changes nothing; the full S2A grounds each agent locally."""
    torch.manual_seed(0)
    B, N, M, D = 2, 5, CPU.encoder.n_scene_queries, CPU.encoder.hidden_dim
    F, Z = torch.randn(B, N, D), torch.randn(B, M, D)
    pos, vel, head = torch.randn(B, N, 2) * 10, torch.randn(B, N, 2), torch.randn(B, N)
    valid = torch.ones(B, N, dtype=torch.bool)
    ref = torch.randn(B, M, 2) * 20
    perm = torch.randperm(M)
    a1 = SceneToAgent(CPU.encoder, CPU.replace(s2a_rel=False, gsf=False).ablations)
    full = SceneToAgent(CPU.encoder, CPU.ablations)
    with torch.no_grad():
        assert torch.allclose(
            a1(F, valid, pos, vel, head, Z, ref), a1(F, valid, pos, vel, head, Z[:, perm], ref), atol=1e-6
        )
        assert not torch.allclose(
            full(F, valid, pos, vel, head, Z, ref), full(F, valid, pos, vel, head, Z[:, perm], ref), atol=1e-4
        )


def test_gsf_off_passes_the_grounded_tokens_through():
    model = _model(CPU.replace(gsf=False))
    Ft = torch.randn(2, 4, CPU.encoder.hidden_dim)
    assert torch.equal(
        model.gsf(
            Ft,
            torch.ones(2, 4, dtype=torch.bool),
            torch.zeros(2, 4, 2),
            torch.zeros(2, 3, CPU.encoder.hidden_dim),
            torch.zeros(2, 3, 2),
        ),
        Ft,
    )


def _changed(cfg, edit) -> bool:
    model = _model(cfg)
    batch = siptraj.example_batch(cfg, 2, seed=6)
    with torch.no_grad():
        a = model(batch).trajectories
        b = model(edit(batch)).trajectories
    return not torch.allclose(a, b, atol=1e-6)


def test_b1_without_physics_query_the_descriptor_never_enters():
    def edit(b):
        return dataclasses.replace(b, phys=b.phys + 0.7)

    assert _changed(CPU, edit)
    assert not _changed(CPU.replace(physics_query=False), edit)


def test_use_bev_off_ignores_the_bev():
    def edit(b):
        return dataclasses.replace(b, bev=torch.randn_like(b.bev) * 3)

    assert _changed(CPU, edit)
    assert not _changed(CPU.replace(use_bev=False), edit)


def test_a2s_off_scene_queries_ignore_the_agents():
    cfg_off = CPU.replace(a2s=False)

    def scene_memory(cfg, batch):
        model = _model(cfg)
        with torch.no_grad():
            return model(batch).scene_memory

    batch = siptraj.example_batch(CPU, 2, seed=7)
    moved = dataclasses.replace(batch, agent_hist=batch.agent_hist * 1.3, agent_pos=batch.agent_pos + 2.0)
    assert not torch.allclose(scene_memory(CPU, batch), scene_memory(CPU, moved), atol=1e-5)
    assert torch.allclose(scene_memory(cfg_off, batch), scene_memory(cfg_off, moved), atol=1e-6)


def test_b2_trains_without_physics_losses():
    batch = siptraj.example_batch(CPU, 2, seed=8)
    model = _model(CPU)
    out = model(batch)
    full = siptraj_loss(out, batch, CPU)
    b2 = siptraj_loss(out, batch, CPU.replace(physics_losses=False))
    names = {"accel", "jerk", "curvature", "feasibility_all"}
    assert names <= set(full.terms) and not names & set(b2.terms)
    physics = (
        CPU.losses.lambda_a * full.terms["accel"]
        + CPU.losses.lambda_j * full.terms["jerk"]
        + CPU.losses.lambda_c * full.terms["curvature"]
        + CPU.losses.w_feasibility_all * full.terms["feasibility_all"]
    )
    assert float(physics.detach()) > 0
    assert torch.allclose(full.total - physics, b2.total, rtol=1e-5)


def test_attention_masks_are_exact_and_empty_rows_are_zero():
    torch.manual_seed(0)
    attn = MultiHeadAttention(16, 4)
    q, kv = torch.randn(2, 3, 16), torch.randn(2, 5, 16)
    valid = torch.tensor([[True, True, False, False, False], [False] * 5])
    out = attn(q, kv, kv, valid=valid)
    assert torch.isfinite(out).all()
    assert torch.allclose(out[1], attn.out_proj.bias.expand(3, 16))  # no valid key: zero update
    kv2 = kv.clone()
    kv2[0, 2:] = 1e3  # masked keys can be anything
    assert torch.allclose(out[0], attn(q, kv2, kv2, valid=valid)[0], atol=1e-6)


def test_deformable_sampling_follows_the_bev_grid_convention():
    """A BEV whose channel 0 holds the BEV-frame x of each cell and channel 1 its y: sampling at a
    target-frame point returns that point's BEV-frame coordinates."""
    cfg = CPU
    hx, hy = cfg.data.bev_half_extent_m
    xs = (np.arange(cfg.data.bev_width) + 0.5) * cfg.data.bev_resolution_m - hx
    ys = (np.arange(cfg.data.bev_height) + 0.5) * cfg.data.bev_resolution_m - hy
    bev = torch.tensor(np.stack(np.meshgrid(xs, ys, indexing="xy")), dtype=torch.float32)[None]
    world_from_bev = se2(10.0, -5.0, 0.4)
    world_from_target = se2(14.0, -2.0, -0.9)
    bev_from_target = torch.tensor(bev_from_frame(cfg.data, world_from_bev) @ world_from_target, dtype=torch.float32)[
        None
    ]
    pts = torch.tensor([[[3.0, 1.0], [-7.5, 4.2], [0.0, 0.0]]])
    grid = target_to_grid(pts, bev_from_target)
    sampled = torch.nn.functional.grid_sample(bev, grid[:, :, None, :], align_corners=False)[0, :, :, 0].T
    expect = (np.linalg.inv(world_from_bev) @ world_from_target @ np.c_[pts[0].numpy(), np.ones(3)].T)[:2].T
    assert np.allclose(sampled.numpy(), expect, atol=1e-4)
    layer = DeformableBEVAttention(16, 4, 2, value_channels=2)
    assert layer(torch.randn(1, 3, 16), pts, bev, bev_from_target).shape == (1, 3, 16)


def test_batch_validation_names_the_field():
    batch = siptraj.example_batch(CPU, 2, seed=9)
    batch.validate(CPU.data)
    with pytest.raises(siptraj.BatchError, match="bev: expected shape"):
        dataclasses.replace(batch, bev=batch.bev[:, :3]).validate(CPU.data)
    bad = batch.phys.clone()
    bad[0, 2] = float("nan")
    with pytest.raises(siptraj.BatchError, match="phys: contains NaN"):
        dataclasses.replace(batch, phys=bad).validate(CPU.data)
    mask = batch.agent_mask.clone()
    mask[1, 0, -1] = False
    with pytest.raises(siptraj.BatchError, match="target .slot 0. must be valid"):
        dataclasses.replace(batch, agent_mask=mask).validate(CPU.data)
    with pytest.raises(siptraj.BatchError, match="agent_hist: expected shape"):
        dataclasses.replace(batch, agent_hist=batch.agent_hist[..., :10]).validate(CPU.data)


def test_the_readme_entry_points_exist():
    assert siptraj.training.losses.siptraj_loss is siptraj.siptraj_loss
    assert callable(siptraj.evaluation.metrics.prediction_metrics)
    cfg = siptraj.SIPTrajConfig.preset("cpu").replace(physics_query=False)
    out = siptraj.SIPTraj(cfg)(siptraj.example_batch(cfg, batch_size=2, seed=0))
    assert out.trajectories.shape == (2, cfg.decoder.n_modes, cfg.data.future_steps, 2) and out.probabilities.shape == (
        2,
        cfg.decoder.n_modes,
    )


@pytest.mark.parametrize("a2s", [True, False])
def test_packed_pre_encoder_equals_the_unpacked_computation_and_its_gradients(a2s):
    cfg = CPU.replace(max_agents=8, a2s=a2s)
    batch = _pad(siptraj.example_batch(cfg, 3, seed=5), 4, seed=6)
    assert (~batch.agent_mask.any(-1)).any() and batch.agent_mask.any(-1).any()
    enc = _model(cfg).pre_encoder
    params = list(enc.parameters())
    results = []
    for packed in (True, False):
        enc.packed = packed
        hist = batch.agent_hist.clone().requires_grad_(True)
        H, F = enc(hist, batch.agent_mask, batch.agent_pos)
        loss = F.sum() + (0.0 if H is None else H.square().sum())
        results.append((H, F, torch.autograd.grad(loss, [hist, *params], allow_unused=True)))
    (H, F, g), (H0, F0, g0) = results
    assert (H is None) == (not a2s) == (H0 is None)
    if a2s:
        assert torch.allclose(H, H0, atol=1e-5)
    assert torch.allclose(F, F0, atol=1e-5)
    assert F[~batch.agent_mask.any(-1)].abs().max() == 0
    for a, b in zip(g, g0):
        assert (a is None) == (b is None)
        if a is not None:
            assert torch.allclose(a, b, atol=1e-5, rtol=1e-4)


def test_deferred_pointwise_bev_equals_the_full_map_near_and_beyond_its_edge():
    """W B(x) + b B(1) == B(W x + b): sampling points inside, across and outside the map."""
    from siptraj.model.layers.deformable import DeferredBEV

    g = torch.Generator().manual_seed(3)
    B, Cx, Cv, Hh, Ww = 2, 5, 8, 6, 7
    x = torch.randn(B, Cx, Hh, Ww, generator=g, dtype=torch.float64)
    W = torch.randn(Cv, Cx, generator=g, dtype=torch.float64)
    b = torch.randn(Cv, generator=g, dtype=torch.float64) + 2.0  # a large bias: the edge share shows
    layer = DeformableBEVAttention(8, 2, 3, offset_scale_m=6.0, value_channels=Cv).double()
    with torch.no_grad():
        layer.offsets.weight.normal_(0.0, 1.0, generator=g)
    query = torch.randn(B, 5, 8, generator=g, dtype=torch.float64, requires_grad=True)
    ref = torch.tensor([[-9.0, 0.0], [-3.2, 2.9], [0.0, 0.0], [3.4, -3.0], [8.0, 8.0]], dtype=torch.float64)
    ref = ref.expand(B, 5, 2)
    bev_from_target = torch.eye(3, dtype=torch.float64).expand(B, 3, 3).clone()
    bev_from_target[:, 0, 0] = bev_from_target[:, 1, 1] = 1.0 / 3.5  # the map spans +-3.5 m
    full = torch.nn.functional.conv2d(x, W[:, :, None, None], b)  # the oracle: the whole map, 1x1 conv
    out_full = layer(query, ref, full, bev_from_target)
    out_def = layer(query, ref, DeferredBEV(x, W, b), bev_from_target)
    assert torch.allclose(out_def, out_full, atol=1e-12)
    assert torch.allclose(DeferredBEV(x, W, b).materialise(), full, atol=1e-12)
    g_full = torch.autograd.grad(out_full.square().sum(), [query, *layer.parameters()])
    g_def = torch.autograd.grad(out_def.square().sum(), [query, *layer.parameters()])
    for a, c in zip(g_full, g_def):
        assert torch.allclose(a, c, atol=1e-10)
    # the points straddle the edge: the in-map share B(1) is not 1 everywhere, so the bias term is tested
    ones = torch.ones(B, 1, Hh, Ww, dtype=torch.float64)
    share = torch.nn.functional.grid_sample(ones, ref[:, :, None] / 3.5, align_corners=False)
    assert share.min() < 0.5 and share.max() == 1.0


def _double_batch(cfg, n, seed):
    batch = siptraj.example_batch(cfg, n, seed=seed)
    dbl = {
        f.name: getattr(batch, f.name).double()
        for f in dataclasses.fields(batch)
        if isinstance(getattr(batch, f.name), torch.Tensor) and getattr(batch, f.name).is_floating_point()
    }
    return dataclasses.replace(batch, **dbl)


def _assert_same_outputs_and_gradients(model, batch, cfg, settings):
    """Run ``model`` (float64) on ``batch`` once per setting (a callable applied to the model
    first) and compare the trajectories and every parameter's gradient with the first run's."""
    results = []
    for setting in settings:
        setting(model)
        model.zero_grad(set_to_none=True)
        out = model(batch)
        siptraj_loss(out, batch, cfg).total.backward()
        results.append((out.trajectories.detach(), {n: p.grad.clone() for n, p in model.named_parameters()}))
    (y0, g0), *others = results
    scale = max(v.abs().max().item() for v in g0.values())
    for y1, g1 in others:
        assert torch.allclose(y0, y1, atol=1e-10)
        assert g0.keys() == g1.keys()
        for n in g0:
            assert torch.allclose(g0[n], g1[n], atol=1e-9 * scale, rtol=1e-7), n


def test_cpu_preset_with_the_deferred_bev_gives_todays_outputs_and_gradients():
    model = _model(CPU).double()

    def defer(on):
        return lambda m: setattr(m.bev_adapter, "defer_pointwise", on)

    _assert_same_outputs_and_gradients(model, _double_batch(CPU, 3, 11), CPU, [defer(False), defer(True)])


def test_cpu_preset_with_one_row_gradient_buffer_gives_the_separate_gradients():
    model = _model(CPU).double()

    batch = _double_batch(CPU, 3, 13)
    assert isinstance(model.bev_adapter(batch.bev).shared, SharedRows)  # the path under test is taken

    def share(on):
        return lambda m: setattr(m.bev_adapter, "share_row_gradient", on)

    _assert_same_outputs_and_gradients(model, batch, CPU, [share(False), share(True)])


def _attention_path(explicit_max_keys):
    def apply(model):
        for m in model.modules():
            if isinstance(m, MultiHeadAttention):
                m.explicit_max_keys = explicit_max_keys

    return apply


@pytest.mark.parametrize("preset", ["cpu", "av1"])
def test_explicit_attention_products_give_the_fused_kernels_outputs_and_gradients(preset):
    """Every dense attention as explicit products (the default at these sizes) against the fused
    scaled_dot_product_attention everywhere (explicit_max_keys = 0), through a whole model and its loss."""
    cfg = siptraj.SIPTrajConfig.preset(preset)
    model = _model(cfg).double()
    batch = _double_batch(cfg, 3, 5)
    _assert_same_outputs_and_gradients(model, batch, cfg, [_attention_path(0), _attention_path(10**9)])


def test_explicit_attention_with_masks_bias_and_empty_rows_equals_the_fused_kernel():
    torch.manual_seed(3)
    attn = MultiHeadAttention(16, 4).double()
    q, kv = torch.randn(3, 7, 16, dtype=torch.float64), torch.randn(3, 9, 16, dtype=torch.float64)
    valid = torch.rand(3, 7, 9) > 0.4
    valid[1, 2] = False  # a query with no valid key
    valid[2] = False  # a scene with none
    bias = torch.randn(3, 7, 9, 4, dtype=torch.float64)
    runs = []
    for explicit_max_keys in (0, 64):
        attn.explicit_max_keys = explicit_max_keys
        x = q.clone().requires_grad_(True)
        out = attn(x, kv, kv, valid=valid, bias=bias)
        (out * torch.linspace(-1, 1, 16, dtype=torch.float64)).sum().backward()
        runs.append((out.detach(), x.grad))
    assert torch.isfinite(runs[1][0]).all()
    assert torch.allclose(runs[1][0][2], attn.out_proj.bias.expand(7, 16))  # no valid key: zero update
    assert torch.allclose(runs[0][0], runs[1][0], atol=1e-12)
    assert torch.allclose(runs[0][1], runs[1][1], atol=1e-12)


def _folded(on):
    def apply(model):
        for m in model.modules():
            if isinstance(m, MultiHeadAttention):
                m.fold_gathered = on
            elif isinstance(m, (PCAR, PreEncoder)):
                m.factored = on

    return apply


@pytest.mark.parametrize(
    "preset, overrides",
    [("cpu", {}), ("av1", {}), ("av1", {"s2a_rel": True, "gsf": True})],
    ids=["cpu", "av1", "av1-s2a-relations"],
)
def test_folded_gathered_keys_and_factored_layers_give_the_former_outputs_and_gradients(preset, overrides):
    """Gathered keys never projected (the decoder's token projection folded in) and PCAR's and the
    pre-encoder's first layers by parts, against the former computation, through a whole model and
    its loss in float64 (the av1 model with S2A's relations has gathered keys in S2A too)."""
    cfg = siptraj.SIPTrajConfig.preset(preset).replace(**overrides)
    model = _model(cfg).double()
    _assert_same_outputs_and_gradients(model, _double_batch(cfg, 3, 7), cfg, [_folded(False), _folded(True)])


def test_the_network_as_today_gives_the_defaults_outputs_and_gradients():
    """validation.today.todays_model (every benchmark's baseline) switches back every change for
    speed at once; the network computes the same function, to float64 rounding."""
    from validation.today import todays_model

    model = _model(CPU).double()

    def default(m):
        fresh = _model(CPU)
        for a, b in zip(m.modules(), fresh.modules()):
            for name in ("explicit_max_keys", "fold_gathered", "factored", "gather_min_channels"):
                if hasattr(b, name):
                    setattr(a, name, getattr(b, name))
        for name in ("defer_pointwise", "channels_last", "share_row_gradient"):
            setattr(m.bev_adapter, name, getattr(fresh.bev_adapter, name))

    _assert_same_outputs_and_gradients(model, _double_batch(CPU, 3, 2), CPU, [todays_model, default])


def _gathered_attention_by_loops(attn, query, key, value, valid, bias):
    """The attention over gathered keys written out per scene, query and head (the oracle)."""
    B, Lq, Lk, _ = key.shape
    h, dh = attn.n_heads, attn.head_dim
    out = torch.zeros(B, Lq, h * dh, dtype=query.dtype)
    for b in range(B):
        for i in range(Lq):
            q = attn.q_proj(query[b, i]).view(h, dh) / dh**0.5
            k = attn.k_proj(key[b, i]).view(Lk, h, dh)
            v = attn.v_proj(value[b, i]).view(Lk, h, dh)
            for head in range(h):
                keys = [j for j in range(Lk) if valid[b, i, j]]
                if not keys:
                    continue  # no valid key: a zero update
                e = torch.stack([q[head] @ k[j, head] + bias[b, i, j, head] for j in keys])
                a = torch.softmax(e, 0)
                out[b, i, head * dh : (head + 1) * dh] = sum(a[n] * v[j, head] for n, j in enumerate(keys))
    return attn.out_proj(out)


def test_folded_gathered_attention_equals_the_attention_written_out_with_masks_bias_and_empty_sets():
    torch.manual_seed(5)
    attn = MultiHeadAttention(12, 3).double()
    query = torch.randn(2, 4, 12, dtype=torch.float64)
    key, value = torch.randn(2, 4, 6, 12, dtype=torch.float64), torch.randn(2, 4, 6, 12, dtype=torch.float64)
    valid = torch.rand(2, 4, 6) > 0.3
    valid[0, 1] = False  # a query with no valid key: its update is zero, not b_V
    bias = torch.randn(2, 4, 6, 3, dtype=torch.float64)
    expected = _gathered_attention_by_loops(attn, query, key, value, valid, bias)
    for fold in (True, False):
        attn.fold_gathered = fold
        got = attn(query, key, value, valid=valid, bias=bias)
        assert torch.allclose(got, expected, atol=1e-12), fold
    assert torch.allclose(got[0, 1], attn.out_proj.bias)


@pytest.mark.parametrize("scenes", [1, 6], ids=["queries-through-both-layers", "weights-multiplied"])
def test_folded_gathered_attention_with_dropout_and_a_key_input_layer_equals_the_projected_keys(scenes):
    """With dropout the weights do not sum to one, so the value bias is scaled by their sum; the
    layer before the projections (kv_in) folded into them, by the product of the weights or, with
    few queries (2 here, against 16 x 5 / (16 + 5) = 3.8), by taking each query through both
    layers; gradients of every input and weight."""
    from siptraj.model.layers.attention import fold_through

    assert fold_through(16, 5, scenes * 2, 2) == (scenes == 1)  # the path each case takes
    torch.manual_seed(6)
    attn = MultiHeadAttention(16, 2, dropout=0.3).double().train()
    kv_in = torch.nn.Linear(5, 16).double()
    query = torch.randn(scenes, 2, 16, dtype=torch.float64)
    tokens = torch.randn(scenes, 2, 7, 5, dtype=torch.float64)
    runs = []
    for fold in (False, True):
        attn.fold_gathered = fold
        attn.zero_grad(set_to_none=True)
        kv_in.zero_grad(set_to_none=True)
        q, t = query.clone().requires_grad_(True), tokens.clone().requires_grad_(True)
        torch.manual_seed(9)  # the same dropout mask both ways
        out = attn(q, t, t, kv_in=kv_in)
        (out * torch.linspace(-1, 2, 16, dtype=torch.float64)).sum().backward()
        grads = [q.grad, t.grad] + [p.grad for p in (*attn.parameters(), *kv_in.parameters())]
        runs.append((out.detach(), grads))
    assert torch.allclose(runs[0][0], runs[1][0], atol=1e-12)
    for a, b in zip(runs[0][1], runs[1][1]):
        assert torch.allclose(a, b, atol=1e-11)


def test_attention_block_refuses_key_positions_with_a_key_input_layer():
    block = siptraj.model.layers.AttentionBlock(8, 2)
    x, kv = torch.randn(1, 2, 8), torch.randn(1, 2, 3, 5)
    with pytest.raises(ValueError, match="pos_k must be None with kv_in"):
        block(x, kv, pos_k=torch.randn(1, 2, 3, 8), kv_in=torch.nn.Linear(5, 8))


@pytest.mark.parametrize("scenes", [1, 6])
def test_a_key_input_layer_without_bias_folds_like_the_projected_keys(scenes):
    torch.manual_seed(8)
    attn = MultiHeadAttention(16, 2).double()
    kv_in = torch.nn.Linear(5, 16, bias=False).double()
    query, tokens = torch.randn(scenes, 2, 16, dtype=torch.float64), torch.randn(scenes, 2, 7, 5, dtype=torch.float64)
    outs = []
    for fold in (False, True):
        attn.fold_gathered = fold
        outs.append(attn(query, tokens, tokens, kv_in=kv_in))
    assert torch.allclose(outs[0], outs[1], atol=1e-12)
