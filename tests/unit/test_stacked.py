"""The stacked actor-critic against the modules it replaces: losses, gradients, Adam, targets.

The forward itself (each attention form against the modules) is checked in test_attention_forms.py.

The reference is the update as it was written before the stack: each network's own module
forward (the textbook attention of ``networks.SelfAttention``), ``torch.optim.Adam``,
``clip_grad_norm_`` per network and a Polyak step per module.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from a2cper_dist import config
from a2cper_dist.config import NetworkConfig
from a2cper_dist.nn import losses, numpy_maths, stacked
from a2cper_dist.nn.policy import build_actor, build_critic
from a2cper_dist.runtime.learner import Learner
from a2cper_dist.runtime.types import SampledBatch, TransitionBatch

CPU = torch.device("cpu")
NO_GRADIENT = {"encoder.attention.key.bias"}
"""A key bias adds ``q_i . b_k`` to every score of query i: softmax over keys cancels it, so its
gradient is 0 up to rounding, and Adam (which divides by the gradient's size) turns that rounding
into steps of the full learning rate. Its gradients are compared (near 0 on both sides); its
values after Adam are not."""


def test_modules_are_views_of_the_stack() -> None:
    net = NetworkConfig()
    actor, critic = build_actor(net, 4, 2), build_critic(net, 4, 2)
    state = copy.deepcopy(critic.state_dict())
    stack = stacked.FlatStack([actor, critic], CPU, requires_grad=True)
    assert set(critic.state_dict()) == set(state)
    assert all(torch.equal(critic.state_dict()[k], state[k]) for k in state)  # built from the modules' values
    with torch.no_grad():
        stack.flat[1].add_(1.0)
    assert all(torch.equal(critic.state_dict()[k], state[k] + 1.0) for k in state)  # reads the stack
    critic.load_state_dict(state)
    assert torch.equal(stack.flat[1], torch.cat([state[n].reshape(-1) for n in stack.names]))  # writes it
    twin = copy.deepcopy({"stack": stack, "critic": critic})
    with torch.no_grad():
        twin["stack"].flat[1].zero_()
    assert all(not v.any() for v in twin["critic"].state_dict().values())  # the copy views the copied stack
    assert stack.flat[1].any()


def test_mismatched_modules_are_refused() -> None:
    a = build_actor(NetworkConfig(hidden=32), 4, 2)
    b = build_critic(NetworkConfig(hidden=64), 4, 2)
    with pytest.raises(ValueError, match="same parameter names and shapes"):
        stacked.FlatStack([a, b], CPU, requires_grad=False)


def test_clip_rows_is_clip_grad_norm_per_row() -> None:
    torch.manual_seed(0)
    grads = [torch.randn(3, 5) * 4, torch.randn(7) * 4]
    rows = torch.stack([torch.cat([g.reshape(-1) for g in grads]), torch.full((22,), 1e-3)])
    norms = stacked.clip_rows_(rows, 2.0)
    params = [torch.zeros_like(g, requires_grad=True) for g in grads]
    for p, g in zip(params, grads):
        p.grad = g.clone()
    want = torch.nn.utils.clip_grad_norm_(params, 2.0)
    torch.testing.assert_close(norms[0], want)
    torch.testing.assert_close(rows[0], torch.cat([p.grad.reshape(-1) for p in params]))
    torch.testing.assert_close(rows[1], torch.full((22,), 1e-3))  # under the norm: untouched


def test_stacked_adam_is_torch_adam_with_a_learning_rate_per_row() -> None:
    torch.manual_seed(0)
    flat = torch.randn(2, 9, requires_grad=True)
    rows = [flat.detach()[i].clone().requires_grad_(True) for i in range(2)]
    ours = stacked.StackedAdam(flat, [1e-2, 3e-3])
    ref = torch.optim.Adam([{"params": [rows[0]], "lr": 1e-2}, {"params": [rows[1]], "lr": 3e-3}])
    for step in range(5):
        g = torch.randn(2, 9) * (step + 1)
        flat.grad = g.clone()
        rows[0].grad, rows[1].grad = g[0].clone(), g[1].clone()
        ours.step()
        ref.step()
    torch.testing.assert_close(flat.detach(), torch.stack([r.detach() for r in rows]))
    state = ours.state_dict()
    fresh = stacked.StackedAdam(torch.zeros(2, 9, requires_grad=True), [1e-2, 3e-3])
    fresh.load_state_dict(state)
    assert fresh.steps == 5 and torch.equal(fresh.exp_avg_sq, ours.exp_avg_sq)
    with pytest.raises(ValueError, match="shape"):
        stacked.StackedAdam(torch.zeros(2, 4, requires_grad=True), [1.0, 1.0]).load_state_dict(state)


# ----------------------------------------------------------------------------- one whole update


def _batch(k: int, b: int, seed: int) -> SampledBatch:
    rng = np.random.default_rng(seed)
    data = TransitionBatch(
        obs=(rng.standard_normal((k, b, 4)) * 2).astype(np.float32), action=rng.integers(0, 2, (k, b)),
        reward=rng.standard_normal((k, b)).astype(np.float32),
        next_obs=(rng.standard_normal((k, b, 4)) * 2).astype(np.float32),
        discount=np.full((k, b), 0.97, np.float32), terminated=(rng.random((k, b)) < 0.1).astype(np.float32),
        behaviour_probs=np.full((k, b, 2), 0.5, np.float32))
    return SampledBatch(data, np.zeros((k, b), np.int64), np.zeros((k, b), np.int64),
                        rng.uniform(0.2, 1.0, (k, b)).astype(np.float32))


class Reference:
    """The update as written before the stack: one module per network."""

    def __init__(self, cfg: config.Config, actor, critic, target_actor, target_critic) -> None:
        self.cfg = cfg
        self.actor, self.critic = actor, critic
        self.target_actor, self.target_critic = target_actor, target_critic
        lc = cfg.learner
        self.opt = torch.optim.Adam([{"params": list(actor.parameters()), "lr": lc.actor_lr},
                                     {"params": list(critic.parameters()), "lr": lc.critic_lr}], fused=True)
        self.updates = 0

    def update(self, sampled: SampledBatch) -> tuple[list[dict[str, float]], list[list[torch.Tensor]], np.ndarray]:
        lc = self.cfg.learner
        d = TransitionBatch(*(torch.tensor(a) for a in sampled.data))
        w = torch.tensor(sampled.weights)
        stats, grads, deltas = [], [], []
        for k in range(w.shape[0]):
            with torch.no_grad():
                y = losses.expected_sarsa_target(d.reward[k], d.discount[k], d.terminated[k],
                                                 self.target_actor(d.next_obs[k]).softmax(-1),
                                                 self.target_critic(d.next_obs[k]))
            q = self.critic(d.obs[k])
            q_a = q.gather(1, d.action[k].unsqueeze(1)).squeeze(1)
            delta = y - q_a
            critic_loss = losses.critic_loss(delta, w[k], lc.critic_loss)
            actor_loss, ent = losses.actor_loss_all_actions(self.actor(d.obs[k]), q, w[k], lc.entropy_coef)
            self.opt.zero_grad()
            (critic_loss + actor_loss).backward()
            for net in (self.actor, self.critic):
                torch.nn.utils.clip_grad_norm_(list(net.parameters()), lc.max_grad_norm)
            grads.append([p.grad.clone() for net in (self.actor, self.critic) for p in net.parameters()])
            self.opt.step()
            self.updates += 1
            if self.updates % lc.target_update_period == 0:
                for net, target in ((self.actor, self.target_actor), (self.critic, self.target_critic)):
                    losses.polyak_update(net.parameters(), target.parameters(), lc.tau)
            stats.append({"critic_loss": float(critic_loss), "actor_loss": float(actor_loss), "entropy": float(ent)})
            deltas.append(delta.detach().numpy())
        return stats, grads, np.stack(deltas)


@pytest.mark.parametrize("encoder", ["attention", "mlp"])
def test_update_equals_the_module_update(encoder: str) -> None:
    cfg = config.load(None, ["learner.device=cpu", f"network.encoder={encoder}", "learner.target_update_period=2",
                             "learner.tau=0.3", "learner.max_grad_norm=0.5", "learner.batches_per_call=4"])
    learner = Learner(cfg, obs_dim=4, num_actions=2)
    algo = learner.algo
    nets = {name: copy.deepcopy(algo.networks[name]) for name in ("actor", "critic", "target_actor", "target_critic")}
    for module in nets.values():  # plain parameters again, not views of the stack
        for p in module.parameters():
            p.data = p.data.clone()
            p.requires_grad_(True)
    ref = Reference(cfg, nets["actor"], nets["critic"], nets["target_actor"], nets["target_critic"])
    captured = []
    real_step = algo.optimizer.step

    def step() -> None:  # the clipped gradient each update applies
        captured.append(algo.online.flat.grad.clone())
        real_step()

    algo.optimizer.step = step
    for call in range(3):
        sampled = _batch(4, 64, seed=call)
        want_stats, want_grads, want_delta = ref.update(sampled)
        got_prios = learner.update(sampled)
        want_prios = numpy_maths.priorities(want_delta, cfg.replay.eps, cfg.replay.alpha)
        np.testing.assert_allclose(got_prios, want_prios, rtol=1e-4, atol=1e-6)
        for k, grads in enumerate(want_grads):
            got = captured[call * 4 + k]
            n_actor = len(grads) // 2
            for row, (net, part) in enumerate((("actor", grads[:n_actor]), ("critic", grads[n_actor:]))):
                by_name = dict(zip((n for n, _ in nets[net].named_parameters()), part))
                torch.testing.assert_close(got[row], torch.cat([by_name[n].reshape(-1) for n in algo.online.names]),
                                           rtol=1e-4, atol=1e-6)
        for key in ("critic_loss", "actor_loss", "entropy"):
            assert learner.metrics[key] == pytest.approx(np.mean([s[key] for s in want_stats]), rel=1e-4, abs=1e-6)
        for name, module in nets.items():
            for (pname, p), q in zip(module.named_parameters(), algo.networks[name].parameters()):
                if pname not in NO_GRADIENT:
                    torch.testing.assert_close(q, p.detach(), rtol=1e-4, atol=1e-5, msg=f"{name}.{pname}")
    assert learner.updates == ref.updates == 12


def test_compiled_update_equals_the_eager_one() -> None:
    """torch.compile of the loss and the targets: the same numbers to float32 rounding."""
    eager = Learner(config.load(None, ["learner.device=cpu", "learner.compile=eager"]), obs_dim=4, num_actions=2)
    compiled = copy.deepcopy(eager)
    compiled.algo.compile("blocking")
    assert compiled.algo.compile_status().startswith("compiled in"), compiled.algo.compile_status()
    for call in range(2):
        sampled = _batch(4, 128, seed=10 + call)
        np.testing.assert_allclose(compiled.update(sampled), eager.update(sampled), rtol=1e-4, atol=1e-6)
    for a, b in zip(eager.algo.networks.values(), compiled.algo.networks.values()):
        for (name, p), q in zip(a.named_parameters(), b.parameters()):
            if name not in NO_GRADIENT:
                torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-5)
    assert compiled.updates == eager.updates == 8


def test_the_cuda_graph_path_runs_on_the_cpu() -> None:
    """``reduce-overhead`` (CUDA graphs on a GPU learner) skips graphs for CPU tensors, so the path that
    marks each step and copies the outputs runs here; a failed compile falls back to eager."""
    from a2cper_dist.nn.compiled import Compiled

    def fn(x: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        y = (x * 2).sum()
        return y, {"mean": x.mean()}

    c = Compiled(fn, "blocking", CPU, "test", cuda_graphs=True)
    c.warm_up((torch.ones(3, requires_grad=True),), backward=True)
    assert c.status().startswith("compiled in"), c.status()
    x = torch.arange(3.0, requires_grad=True)
    y, stats = c(x)
    y.backward()
    assert float(y) == 6.0 and float(stats["mean"]) == 1.0 and torch.equal(x.grad, torch.full((3,), 2.0))

    def broken(x: torch.Tensor) -> torch.Tensor:
        raise RuntimeError("no compiler here")

    b = Compiled(broken, "blocking", CPU, "broken")
    b.warm_up((torch.ones(1),), backward=False)
    assert b.status().startswith("failed: RuntimeError") and b.twin is None


def test_without_a_cxx_compiler_the_update_stays_eager(monkeypatch: pytest.MonkeyPatch) -> None:
    from a2cper_dist.nn import compiled

    monkeypatch.setattr(compiled, "CXX", ("no-such-compiler-a2cper",))
    c = compiled.Compiled(lambda x: x + 1, "blocking", CPU, "test")
    c.warm_up((torch.ones(1),), backward=False)
    assert c.twin is None and c.status().startswith("failed: no C++ compiler")
    assert float(c(torch.ones(1))[0]) == 2.0
