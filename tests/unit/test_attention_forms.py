"""Each fast form of the encoder against the one definition of its maths (``networks``' modules), in one place.

The forms (``nn/forms.py``): the bilinear attention and the textbook one, each in torch (the
learner, stacked over N networks; the ONNX export's ``ActingForm``) and in numpy (the workers'
``NumpyNetwork``), over feature tokens, grouped tokens, embedded categorical tokens, a Dict's parts
and an image's cells. Each gives the module's outputs and attention weights; the torch form also its
gradients.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from a2cper_dist.config import NetworkConfig
from a2cper_dist.nn import forms, stacked
from a2cper_dist.nn.features import stem_images
from a2cper_dist.nn.networks import Features, FeatureTokenizer, GroupTokenizer, Image
from a2cper_dist.nn.policy import ActingForm, ActingPolicy, acting_params, build_actor, build_critic, prepared_params

CPU = torch.device("cpu")

# (features, max_tokens, form): feature tokens in both forms, and grouped tokens (textbook only).
SHAPES = [(4, 16, "bilinear"), (4, 16, "textbook"), (6, 16, "bilinear"), (6, 16, "textbook"), (2, 16, "bilinear"),
          (12, 16, "textbook"), (40, 8, "textbook"), (13, 4, "textbook")]
WAYS = ["learner", "numpy", "export"]
"""learner: ``stacked.forward`` over the actor and the critic at once (torch); numpy: what a worker runs;
export: ``ActingForm``, the module the ONNX export traces (torch, from the acting constants)."""


def _nets(features: int, max_tokens: int, heads: int = 2, actions: int = 3):
    torch.manual_seed(features * 10 + max_tokens)
    net = NetworkConfig(d_model=16, num_heads=heads, hidden=24, max_tokens=max_tokens)
    actor, critic = build_actor(net, features, actions), build_critic(net, features, actions)
    with torch.no_grad():  # away from the initial values, so every parameter shows in the outputs
        for m in (actor, critic):
            for p in m.parameters():
                p.add_(torch.randn_like(p) * 0.3)
    return actor, critic


def _outputs(way: str, form: str, actor, critic, x: torch.Tensor) -> np.ndarray:
    """[2, B, A]: the actor's logits and the critic's Q of one way of running a form."""
    f = x.shape[1]
    heads = actor.encoder.attention.num_heads
    if way == "learner":
        stack = stacked.FlatStack([actor, critic], CPU, requires_grad=False)
        with torch.no_grad():
            return stacked.forward(x, stack.params(), "attention", heads, form).numpy()
    if way == "numpy":
        from a2cper_dist.nn.numpy_net import NumpyNetwork

        nets = [NumpyNetwork({k: v.numpy() for k, v in prepared_params(m, f, form).items()}, "attention", heads, form)
                for m in (actor, critic)]
        return np.stack([net(x.numpy()) for net in nets])
    assert form == forms.choose_form(forms.encoder_params(acting_params(actor)), f)  # the export runs the acting form
    with torch.no_grad():
        return np.stack([ActingForm(m, f)(x).numpy() for m in (actor, critic)])


def _acting_form(features: int, max_tokens: int) -> str:
    return "bilinear" if features <= min(max_tokens, forms.BILINEAR_MAX_TOKENS) else "textbook"


@pytest.mark.parametrize("way, features, max_tokens, form",
                         [(w, *s) for w in WAYS for s in SHAPES if w != "export" or s[2] == _acting_form(*s[:2])])
def test_each_form_gives_the_modules_outputs(way: str, features: int, max_tokens: int, form: str) -> None:
    actor, critic = _nets(features, max_tokens)
    x = torch.randn(17, features) * 2.0
    with torch.no_grad():
        want = torch.stack([actor(x), critic(x)]).numpy()
    np.testing.assert_allclose(_outputs(way, form, actor, critic, x), want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("way", WAYS)
def test_the_mlp_encoder_in_each_way_gives_the_modules_outputs(way: str) -> None:
    torch.manual_seed(3)
    net = NetworkConfig(encoder="mlp", hidden=24)
    actor, critic = build_actor(net, 5, 3), build_critic(net, 5, 3)
    x = torch.randn(13, 5) * 2.0
    with torch.no_grad():
        want = torch.stack([actor(x), critic(x)]).numpy()
        if way == "learner":
            got = stacked.forward(x, stacked.FlatStack([actor, critic], CPU, requires_grad=False).params(), "mlp", 1)
        elif way == "export":
            got = torch.stack([ActingForm(m, 5)(x) for m in (actor, critic)])
        else:
            got = np.stack([ActingPolicy(m, seed=0).outputs(x.numpy()) for m in (actor, critic)])
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("xp", ["torch", "numpy"])
@pytest.mark.parametrize("features, max_tokens, form", SHAPES)
def test_each_form_gives_the_modules_attention_weights(xp: str, features: int, max_tokens: int, form: str) -> None:
    actor, _ = _nets(features, max_tokens)
    x = torch.randn(9, features) * 2.0
    with torch.no_grad():
        want = actor.encoder.attention_weights(x).numpy()  # [B, H, T, T]
        p = forms.encoder_params(prepared_params(actor, features, form))
    if xp == "numpy":
        p = {k: v.numpy() for k, v in p.items()}
    with torch.no_grad():
        _, probs = forms.attention_encoder(forms.NUMPY if xp == "numpy" else forms.TORCH,
                                           x.numpy() if xp == "numpy" else x, p, 2, form, want_probs=True)
    got = probs[0] if xp == "numpy" else probs[0].numpy()
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(got.sum(-1), 1.0, atol=1e-5)


@pytest.mark.parametrize("features, max_tokens, form", SHAPES)
def test_the_learner_form_gives_the_modules_gradients(features: int, max_tokens: int, form: str) -> None:
    actor, critic = _nets(features, max_tokens)
    x = torch.randn(11, features)
    (actor(x).pow(2).sum() + critic(x).sum()).backward()
    want = torch.stack([torch.cat([p.grad.reshape(-1) for p in m.parameters()]) for m in (actor, critic)])
    names = [n for n, _ in actor.named_parameters()]
    stack = stacked.FlatStack([actor, critic], CPU, requires_grad=True)
    out = stacked.forward(x, stack.params(), "attention", 2, form)
    (out[0].pow(2).sum() + out[1].sum()).backward()
    order = {n: i for i, n in enumerate(stack.names)}
    offsets = np.cumsum([0, *stack.sizes])
    got = torch.cat([stack.flat.grad[:, offsets[order[n]]:offsets[order[n] + 1]] for n in names], 1)
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)


def test_the_acting_policy_shows_the_acting_forms_weights() -> None:
    actor, _ = _nets(40, 8)
    assert isinstance(actor.encoder.tokens, GroupTokenizer) and actor.encoder.tokens.num_tokens == 8
    x = np.random.default_rng(0).standard_normal((5, 40)).astype(np.float32)
    with torch.no_grad():
        want = actor.encoder.attention_weights(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(ActingPolicy(actor, seed=0).attention(x), want, rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="no attention encoder"):
        ActingPolicy(build_actor(NetworkConfig(encoder="mlp"), 4, 2), seed=0).attention(x[:, :4])


def test_the_form_that_acts_is_bilinear_only_at_a_few_feature_tokens() -> None:
    few, _ = _nets(forms.BILINEAR_MAX_TOKENS, 16)
    more, _ = _nets(forms.BILINEAR_MAX_TOKENS + 1, 16)
    assert isinstance(more.encoder.tokens, FeatureTokenizer)
    assert forms.choose_form(forms.encoder_params(acting_params(few)), forms.BILINEAR_MAX_TOKENS) == "bilinear"
    assert forms.choose_form(forms.encoder_params(acting_params(more)), forms.BILINEAR_MAX_TOKENS + 1) == "textbook"
    assert "encoder.coef" in prepared_params(few, forms.BILINEAR_MAX_TOKENS)
    assert "encoder.coef" not in prepared_params(more, forms.BILINEAR_MAX_TOKENS + 1)
    with pytest.raises(ValueError, match="bilinear form is for at most"):
        forms.score_index(forms.BILINEAR_MAX_TOKENS + 1, 2)


CATEGORICAL = [Features(1, (500,)), Features(3, (4, 5, 2))]
"""A Discrete observation (Taxi's 500 states: one embedded token) and a MultiDiscrete one (a token per component)."""


def _categorical_x(features: Features, b: int) -> torch.Tensor:
    rng = np.random.default_rng(int(features))
    offsets = np.cumsum((0, *features.cardinalities[:-1]))
    values = np.stack([rng.integers(0, n, b) for n in features.cardinalities], 1)
    return torch.from_numpy((values + offsets).astype(np.float32))


@pytest.mark.parametrize("encoder", ["attention", "mlp"])
@pytest.mark.parametrize("way", WAYS)
@pytest.mark.parametrize("features", CATEGORICAL, ids=["discrete", "multidiscrete"])
def test_categorical_features_in_each_way_give_the_modules_outputs(encoder: str, way: str, features: Features) -> None:
    torch.manual_seed(int(features))
    net = NetworkConfig(encoder=encoder, d_model=16, num_heads=2, hidden=24)
    actor, critic = build_actor(net, features, 3), build_critic(net, features, 3)
    assert not any(p.shape[-1] == 500 for p in actor.parameters())  # an embedding table, not a one-hot input
    x = _categorical_x(features, 21)
    heads = 2 if encoder == "attention" else 1
    with torch.no_grad():
        want = torch.stack([actor(x), critic(x)]).numpy()
        if way == "learner":
            got = stacked.forward(x, stacked.FlatStack([actor, critic], CPU, requires_grad=False).params(), encoder,
                                  heads).numpy()
        elif way == "export":
            got = np.stack([ActingForm(m, int(features))(x).numpy() for m in (actor, critic)])
        else:
            got = np.stack([ActingPolicy(m, seed=0).outputs(x.numpy()) for m in (actor, critic)])
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    assert len({tuple(r) for r in want[0].round(4)}) > 1  # different states, different outputs
    if encoder == "attention":
        w = ActingPolicy(actor, seed=0).attention(x.numpy())
        assert w.shape == (21, 2, int(features), int(features))
        with torch.no_grad():
            np.testing.assert_allclose(w, actor.encoder.attention_weights(x).numpy(), rtol=1e-4, atol=1e-6)


def _dict_features():
    """A nested Dict: an embedded Discrete, a wide Box (grouped), a narrow one (feature tokens), a MultiDiscrete."""
    import gymnasium as gym

    from a2cper_dist.runtime.envs import ObsEncoder

    space = gym.spaces.Dict({"direction": gym.spaces.Discrete(4),
                             "image": gym.spaces.Box(0, 10, (3, 3, 2), np.uint8),
                             "pos": gym.spaces.Tuple((gym.spaces.Box(-1, 1, (2,)), gym.spaces.MultiDiscrete([3, 2])))})
    space.seed(0)
    return ObsEncoder(space).dim, space


def _dict_x(b: int) -> torch.Tensor:
    from a2cper_dist.runtime.envs import ObsEncoder

    features, space = _dict_features()
    return torch.from_numpy(ObsEncoder(space).encode_list([space.sample() for _ in range(b)]))


@pytest.mark.parametrize("encoder", ["attention", "mlp"])
@pytest.mark.parametrize("way", WAYS)
def test_dict_observations_in_each_way_give_the_modules_outputs(encoder: str, way: str) -> None:
    """The image part has a stem of its own (for the attention encoder; the mlp reads its values as features)."""
    features, _ = _dict_features()
    assert [p.key for p in features.parts] == ["direction", "image", "pos[0]", "pos[1]"]
    torch.manual_seed(5)
    net = NetworkConfig(encoder=encoder, d_model=16, num_heads=2, hidden=24, max_tokens=4)
    actor, critic = build_actor(net, features, 3), build_critic(net, features, 3)
    with torch.no_grad():
        for m in (actor, critic):
            for p in m.parameters():
                p.add_(torch.randn_like(p) * 0.3)
    x = _dict_x(19)
    heads = 2 if encoder == "attention" else 1
    with torch.no_grad():
        want = torch.stack([actor(x), critic(x)]).numpy()
        if way == "learner":
            got = stacked.forward(x, stacked.FlatStack([actor, critic], CPU, requires_grad=False).params(), encoder,
                                  heads, image=stem_images(features)).numpy()
        elif way == "export":
            got = np.stack([ActingForm(m, int(features))(x).numpy() for m in (actor, critic)])
        else:
            got = np.stack([ActingPolicy(m, seed=0).outputs(x.numpy()) for m in (actor, critic)])
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    assert len({tuple(r) for r in want[0].round(4)}) > 1


@pytest.mark.parametrize("encoder", ["attention", "mlp"])
@pytest.mark.parametrize("way", WAYS)
def test_a_uint8_dict_row_in_each_way_gives_the_modules_outputs_on_its_float_copy(encoder: str, way: str) -> None:
    """MiniGrid's ``image`` and ``direction``: rows of uint8 (``features.obs_dtype``), which every form reads as it
    read the float32 rows of the same values (the image through its stem, the direction's embedding row)."""
    import gymnasium as gym

    from a2cper_dist.runtime.envs import ObsEncoder

    space = gym.spaces.Dict({"direction": gym.spaces.Discrete(4), "image": gym.spaces.Box(0, 10, (5, 5, 3), np.uint8)})
    space.seed(3)
    enc = ObsEncoder(space)
    x = torch.from_numpy(enc.encode_list([space.sample() for _ in range(11)]))
    assert x.dtype == torch.uint8
    torch.manual_seed(7)
    net = NetworkConfig(encoder=encoder, d_model=16, num_heads=2, hidden=24)
    actor, critic = build_actor(net, enc.dim, 3), build_critic(net, enc.dim, 3)
    with torch.no_grad():
        for m in (actor, critic):
            for p in m.parameters():
                p.add_(torch.randn_like(p) * 0.3)
        want = torch.stack([actor(x.float()), critic(x.float())]).numpy()
        np.testing.assert_allclose(torch.stack([actor(x), critic(x)]).numpy(), want, rtol=1e-5, atol=1e-6)
        if way == "learner":
            got = stacked.forward(x, stacked.FlatStack([actor, critic], CPU, requires_grad=False).params(), encoder,
                                  2 if encoder == "attention" else 1, image=stem_images(enc.dim)).numpy()
        elif way == "export":
            got = np.stack([ActingForm(m, int(enc.dim))(x).numpy() for m in (actor, critic)])
        else:
            got = np.stack([ActingPolicy(m, seed=0).outputs(x.numpy()) for m in (actor, critic)])
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    assert len({tuple(r) for r in want[0].round(4)}) > 1


def test_dict_observations_get_each_parts_tokens_and_the_modules_attention_and_gradients() -> None:
    from a2cper_dist.nn.networks import ConvTokenizer, EmbeddingTokenizer, PartsTokenizer

    features, _ = _dict_features()
    actor, critic = _nets(features, 4)
    tokens = actor.encoder.tokens
    assert isinstance(tokens, PartsTokenizer)
    kinds = [type(t) for t in tokens.parts.values()]
    assert kinds == [EmbeddingTokenizer, ConvTokenizer, FeatureTokenizer, EmbeddingTokenizer]
    assert stem_images(features) == (None, Image(3, 3, 2, "hwc", 0.1), None, None)
    x = _dict_x(9)
    with torch.no_grad():
        want = actor.encoder.attention_weights(x).numpy()
    assert want.shape == (9, 2, 1 + 9 + 2 + 2, 1 + 9 + 2 + 2)  # direction, the image's 3x3 stem cells, 2 + 2
    for xp, arrays in ((forms.TORCH, lambda t: t), (forms.NUMPY, lambda t: t.numpy())):
        p = {k: arrays(v) for k, v in forms.encoder_params(prepared_params(actor, int(features))).items()}
        with torch.no_grad():
            _, probs = forms.attention_encoder(xp, arrays(x), p, 2, want_probs=True, image=stem_images(features))
        np.testing.assert_allclose(np.asarray(probs[0]), want, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(ActingPolicy(actor, seed=0).attention(x.numpy()), want, rtol=1e-4, atol=1e-6)
    (actor(x).pow(2).sum() + critic(x).sum()).backward()
    grads = torch.stack([torch.cat([p.grad.reshape(-1) for p in m.parameters()]) for m in (actor, critic)])
    names = [n for n, _ in actor.named_parameters()]
    stack = stacked.FlatStack([actor, critic], CPU, requires_grad=True)
    out = stacked.forward(x, stack.params(), "attention", 2, image=stem_images(features))
    (out[0].pow(2).sum() + out[1].sum()).backward()
    order = {n: i for i, n in enumerate(stack.names)}
    offsets = np.cumsum([0, *stack.sizes])
    got = torch.cat([stack.flat.grad[:, offsets[order[n]]:offsets[order[n] + 1]] for n in names], 1)
    torch.testing.assert_close(got, grads, rtol=1e-4, atol=1e-5)


IMAGES = [Image(10, 10, 4, "hwc", 1.0), Image(7, 7, 3, "hwc", 0.1), Image(24, 20, 3, "chw", 1 / 255)]
"""MinAtar's grid (bools: scale 1; 25 cells of 2x2), MiniGrid's 7x7x3 (16 cells, the last row and column padded),
and a channels-first frame that is not square (30 cells of 4x4)."""


def _image_nets(image: Image, encoder: str = "attention"):
    f = Features(image.height * image.width * image.channels, image=image)
    torch.manual_seed(f)
    net = NetworkConfig(encoder=encoder, d_model=16, num_heads=2, hidden=24)
    actor, critic = build_actor(net, f, 3), build_critic(net, f, 3)
    with torch.no_grad():
        for m in (actor, critic):
            for p in m.parameters():
                p.add_(torch.randn_like(p) * 0.3)
    high = round(1 / image.scale)  # values within the space: [0, high]
    x = torch.from_numpy(np.random.default_rng(f).integers(0, high + 1, (7, int(f)), dtype=np.uint8))
    return f, actor, critic, x


@pytest.mark.parametrize("encoder", ["attention", "mlp"])
@pytest.mark.parametrize("way", WAYS)
@pytest.mark.parametrize("image", IMAGES, ids=["minatar", "minigrid", "chw"])
def test_an_image_in_each_way_gives_the_modules_outputs(encoder: str, way: str, image: Image) -> None:
    f, actor, critic, x = _image_nets(image, encoder)
    heads = 2 if encoder == "attention" else 1
    with torch.no_grad():
        want = torch.stack([actor(x), critic(x)]).numpy()
        if way == "learner":
            got = stacked.forward(x, stacked.FlatStack([actor, critic], CPU, requires_grad=False).params(), encoder,
                                  heads, image=image).numpy()
        elif way == "export":
            got = np.stack([ActingForm(m, f)(x).numpy() for m in (actor, critic)])
        else:
            got = np.stack([ActingPolicy(m, seed=0).outputs(x.numpy()) for m in (actor, critic)])
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    assert len({tuple(r) for r in want[0].round(4)}) > 1


@pytest.mark.parametrize("image", IMAGES, ids=["minatar", "minigrid", "chw"])
def test_an_images_attention_weights_in_each_namespace_are_the_modules(image: Image) -> None:
    f, actor, _, x = _image_nets(image)
    with torch.no_grad():
        want = actor.encoder.attention_weights(x).numpy()
        p = forms.encoder_params(prepared_params(actor, f))
        _, probs = forms.attention_encoder(forms.TORCH, x, p, 2, want_probs=True, image=image)
    cells = actor.encoder.tokens.grid[0] * actor.encoder.tokens.grid[1]
    assert want.shape == (7, 2, cells, cells)
    np.testing.assert_allclose(probs[0].numpy(), want, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(ActingPolicy(actor, seed=0).attention(x.numpy()), want, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("image", IMAGES, ids=["minatar", "minigrid", "chw"])
def test_the_learner_form_gives_an_image_modules_gradients(image: Image) -> None:
    _, actor, critic, x = _image_nets(image)
    (actor(x).pow(2).sum() + critic(x).sum()).backward()
    want = torch.stack([torch.cat([p.grad.reshape(-1) for p in m.parameters()]) for m in (actor, critic)])
    names = [n for n, _ in actor.named_parameters()]
    stack = stacked.FlatStack([actor, critic], CPU, requires_grad=True)
    out = stacked.forward(x, stack.params(), "attention", 2, image=image)
    (out[0].pow(2).sum() + out[1].sum()).backward()
    order = {n: i for i, n in enumerate(stack.names)}
    offsets = np.cumsum([0, *stack.sizes])
    got = torch.cat([stack.flat.grad[:, offsets[order[n]]:offsets[order[n] + 1]] for n in names], 1)
    torch.testing.assert_close(got, want, rtol=1e-3, atol=5e-5)  # a grouped conv sums in another order
    assert "encoder.tokens.conv.weight" in names and "encoder.tokens.pos" in names
