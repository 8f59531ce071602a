"""losses.py against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from a2cper_dist.nn import losses as L
from a2cper_dist.nn import numpy_maths as M

torch.set_num_threads(1)


def t(x) -> torch.Tensor:
    return torch.tensor(x, dtype=torch.float64)


# --- expected-SARSA target ------------------------------------------------------------------


def test_expected_sarsa_target_terminated_vs_not() -> None:
    rewards = t([1.0, 1.0, 2.0])
    discounts = t([0.81, 0.81, 0.9])
    terminated = t([0.0, 1.0, 0.0])  # the third is a truncation: terminated = 0, it still bootstraps
    next_probs = t([[0.25, 0.75], [0.25, 0.75], [1.0, 0.0]])
    next_q = t([[4.0, 8.0], [4.0, 8.0], [-3.0, 100.0]])
    y = L.expected_sarsa_target(rewards, discounts, terminated, next_probs, next_q)
    # V(s') = 0.25*4 + 0.75*8 = 7 ; y0 = 1 + 0.81*7 = 6.67 ; y1 = 1 (terminated) ; y2 = 2 + 0.9*(-3) = -0.7
    np.testing.assert_allclose(y.numpy(), [6.67, 1.0, -0.7], rtol=1e-12)


def test_expected_sarsa_target_has_no_gradient() -> None:
    q = t([[1.0, 2.0]]).requires_grad_()
    y = L.expected_sarsa_target(t([0.0]), t([1.0]), t([0.0]), t([[0.5, 0.5]]), q)
    assert not y.requires_grad
    assert y.item() == pytest.approx(1.5)


# --- critic loss ----------------------------------------------------------------------------


def test_critic_loss_huber_weighted() -> None:
    delta = t([0.5, -2.0, 3.0, 0.0])
    w = t([1.0, 0.5, 2.0, 1.0])
    # huber(1): 0.5*0.25 = 0.125 ; |-2|-0.5 = 1.5 ; 3-0.5 = 2.5 ; 0
    expected = (1.0 * 0.125 + 0.5 * 1.5 + 2.0 * 2.5 + 0.0) / 4
    assert L.critic_loss(delta, w, "huber").item() == pytest.approx(expected)


def test_critic_loss_mse_weighted() -> None:
    delta = t([0.5, -2.0, 3.0])
    w = t([1.0, 0.5, 2.0])
    expected = (1.0 * 0.125 + 0.5 * 2.0 + 2.0 * 4.5) / 3  # 0.5 * delta^2
    assert L.critic_loss(delta, w, "mse").item() == pytest.approx(expected)


def test_critic_loss_gradient_wrt_q() -> None:
    q = t([1.0, 1.0]).requires_grad_()
    y = t([3.0, 1.5])
    loss = L.critic_loss(y - q, t([1.0, 1.0]), "huber")
    loss.backward()
    # d/dq mean(huber(y - q)): item 0 |delta|=2 > 1 -> -sign/2 = -0.5 ; item 1 delta=0.5 -> -0.5/2 = -0.25
    np.testing.assert_allclose(q.grad.numpy(), [-0.5, -0.25])


def test_critic_loss_rejects_unknown_kind() -> None:
    with pytest.raises(ValueError):
        L.critic_loss(t([1.0]), t([1.0]), "l1")


# --- actor losses ---------------------------------------------------------------------------


def test_entropy_hand_values() -> None:
    logits = t([[0.0, 0.0], [0.0, math.log(3.0)]])  # probs [.5,.5] and [.25,.75]
    expected = [math.log(2.0), -(0.25 * math.log(0.25) + 0.75 * math.log(0.75))]
    np.testing.assert_allclose(L.entropy(logits).numpy(), expected, rtol=1e-12)


def test_actor_loss_all_actions_value_and_gradient() -> None:
    logits = t([[0.0, math.log(3.0)]]).requires_grad_()  # pi = [0.25, 0.75]
    q = t([[2.0, 1.0]])
    loss, ent = L.actor_loss_all_actions(logits, q, t([1.0]), entropy_coef=0.0)
    # V = 0.25*2 + 0.75*1 = 1.25 ; A = [0.75, -0.25] ; sum pi*A = 0.1875 - 0.1875 = 0
    assert loss.item() == pytest.approx(0.0, abs=1e-12)
    loss.backward()
    # d/dz_j sum_a pi_a A_a = pi_j (A_j - sum_a pi_a A_a) = [0.25*0.75, 0.75*(-0.25)] ; loss is its negative
    np.testing.assert_allclose(logits.grad.numpy(), [[-0.1875, 0.1875]], rtol=1e-12)
    assert ent.item() == pytest.approx(-(0.25 * math.log(0.25) + 0.75 * math.log(0.75)))


def test_actor_step_increases_prob_of_higher_q_action() -> None:
    logits = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    q = t([[0.0, 5.0, 1.0]])
    loss, _ = L.actor_loss_all_actions(logits, q, t([1.0]), entropy_coef=0.01)
    loss.backward()
    with torch.no_grad():
        new = (logits - 0.1 * logits.grad).softmax(-1)[0]
    assert new[1] > 1 / 3  # the best action gains
    assert new[0] < 1 / 3  # the worst loses
    assert new[1] > new[2] > new[0]


def test_actor_entropy_term_pushes_toward_uniform_with_equal_q() -> None:
    logits = t([[2.0, 0.0, -1.0]]).requires_grad_()
    q = t([[3.0, 3.0, 3.0]])  # no advantage: only the entropy bonus acts
    loss, ent0 = L.actor_loss_all_actions(logits, q, t([1.0]), entropy_coef=0.5)
    loss.backward()
    with torch.no_grad():
        new_logits = logits - 0.5 * logits.grad
        new_ent = L.entropy(new_logits).item()
    assert new_ent > ent0.item()
    # Gradient of -c*H wrt z_j is c * pi_j (log pi_j + H): positive for the most likely action.
    p = np.exp([2.0, 0.0, -1.0]) / np.exp([2.0, 0.0, -1.0]).sum()
    h = -(p * np.log(p)).sum()
    np.testing.assert_allclose(logits.grad.numpy()[0], 0.5 * p * (np.log(p) + h), rtol=1e-10)


def test_actor_loss_all_actions_importance_weights_scale_items() -> None:
    logits = torch.zeros(2, 2, dtype=torch.float64, requires_grad=True)
    q = t([[1.0, 0.0], [1.0, 0.0]])
    loss, _ = L.actor_loss_all_actions(logits, q, t([1.0, 0.0]), entropy_coef=0.0)
    loss.backward()
    # item 0: pi=[.5,.5], A=[.5,-.5], grad of -(1/2)*sum pi A -> -(1/2)*pi_j*A_j = [-0.125, 0.125]; item 1: w=0
    np.testing.assert_allclose(logits.grad.numpy(), [[-0.125, 0.125], [0.0, 0.0]], rtol=1e-12)


def test_actor_loss_does_not_backprop_into_q() -> None:
    logits = torch.zeros(1, 2, dtype=torch.float64, requires_grad=True)
    q = t([[1.0, 0.0]]).requires_grad_()
    loss, _ = L.actor_loss_all_actions(logits, q, t([1.0]), 0.0)
    loss.backward()
    assert q.grad is None


def test_actor_loss_sampled_ratio_truncation() -> None:
    # pi = [0.25, 0.75]; action 1, mu = 0.05 -> ratio 15, truncated to c = 2.
    # V = 0.25*0 + 0.75*4 = 3 ; A(a=1) = 4 - 3 = 1 ; loss = -2 * log(0.75) * 1
    def run(c: float, mu: float):
        logits = t([[0.0, math.log(3.0)]]).requires_grad_()
        loss, _ = L.actor_loss_sampled(logits, torch.tensor([1]), t([[0.0, 4.0]]), t([mu]), t([1.0]),
                                       entropy_coef=0.0, ratio_clip=c)
        loss.backward()
        return loss.item(), logits.grad.numpy()[0]

    loss, grad = run(2.0, 0.05)
    assert loss == pytest.approx(-2.0 * math.log(0.75))
    # d log pi_1 / dz = [-0.25, 0.25]; grad = -ratio * A * that = [0.5, -0.5]
    np.testing.assert_allclose(grad, [0.5, -0.5], rtol=1e-12)
    # Below the cap the ratio is pi/mu = 0.75/1.5 = 0.5 exactly.
    loss, grad = run(2.0, 1.5)
    assert loss == pytest.approx(-0.5 * math.log(0.75))
    np.testing.assert_allclose(grad, [0.125, -0.125], rtol=1e-12)
    # Raising the cap above 15 uses the full ratio.
    loss, _ = run(100.0, 0.05)
    assert loss == pytest.approx(-15.0 * math.log(0.75))


def test_actor_loss_sampled_entropy_matches_entropy() -> None:
    logits = t([[0.3, -0.2, 1.0]])
    _, ent = L.actor_loss_sampled(logits, torch.tensor([0]), t([[0.0, 0.0, 0.0]]), t([0.3]), t([1.0]), 0.1, 10.0)
    p = np.exp([0.3, -0.2, 1.0]) / np.exp([0.3, -0.2, 1.0]).sum()
    assert ent.item() == pytest.approx(-(p * np.log(p)).sum())


# --- priorities, IS weights, schedules -------------------------------------------------------


def test_priorities_formula() -> None:
    delta = np.array([-3.0, 0.0, 0.999, 15.0])
    p = M.priorities(delta, eps=1.0, alpha=0.5)
    np.testing.assert_allclose(p, [2.0, 1.0, math.sqrt(1.999), 4.0])
    np.testing.assert_allclose(M.priorities(np.array([2.0]), 0.0, 0.0), [1.0])  # alpha 0 = uniform


def test_importance_weights_hand_values() -> None:
    probs = np.array([0.1, 0.2, 0.4])
    w = M.importance_weights(probs, size=5, beta=1.0)
    # (5*P)^-1 = [2, 1, 0.5] ; / max = [1, 0.5, 0.25]
    np.testing.assert_allclose(w, [1.0, 0.5, 0.25], rtol=1e-6)
    w = M.importance_weights(probs, size=5, beta=0.5)
    np.testing.assert_allclose(w, [1.0, math.sqrt(0.5), 0.5], rtol=1e-6)
    np.testing.assert_allclose(M.importance_weights(probs, 5, 0.0), [1.0, 1.0, 1.0])
    assert w.dtype == np.float32


@pytest.mark.parametrize("step, expected", [(-5, 0.4), (0, 0.4), (25, 0.55), (50, 0.7), (100, 1.0), (1000, 1.0)])
def test_linear_schedule(step: int, expected: float) -> None:
    assert M.linear_schedule(0.4, 1.0, 100, step) == pytest.approx(expected)


def test_linear_schedule_zero_duration_is_end() -> None:
    assert M.linear_schedule(0.4, 1.0, 0, 0) == 1.0


def test_n_step_discounts() -> None:
    np.testing.assert_allclose(M.n_step_discounts(0.5, 3), [1.0, 0.5, 0.25, 0.125])


# --- Polyak ---------------------------------------------------------------------------------


def test_polyak_update_quarter() -> None:
    src = [t([1.0, 2.0]), t([[4.0]])]
    dst = [t([5.0, -2.0]), t([[0.0]])]
    L.polyak_update(src, dst, tau=0.25)
    # 0.25*src + 0.75*dst
    np.testing.assert_allclose(dst[0].numpy(), [0.25 + 3.75, 0.5 - 1.5])
    np.testing.assert_allclose(dst[1].numpy(), [[1.0]])
    np.testing.assert_allclose(src[0].numpy(), [1.0, 2.0])  # source untouched


def test_polyak_update_tau_one_copies_module_parameters() -> None:
    torch.manual_seed(0)
    a, b = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    L.polyak_update(a.parameters(), b.parameters(), tau=1.0)
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
        assert pa.data_ptr() != pb.data_ptr()
