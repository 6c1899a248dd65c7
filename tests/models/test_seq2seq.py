"""The seq2seq models: shapes, masking, additive fusion, autoregressive decoding, learning."""

from __future__ import annotations

import pytest
import torch

from models import (
    KeypointDecoder,
    ListeningModel,
    SpeakingModel,
    TextEncoder,
    build_model,
    seq2seq_loss,
)
from tests.models.factories import paper_sized

SMALL = paper_sized(hidden_size=16)


def _mask(lengths: list[int], steps: int = 7) -> torch.Tensor:
    return torch.arange(steps).unsqueeze(0) < torch.tensor(lengths).unsqueeze(1)


def _inputs(batch: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    words = torch.randn(batch, 7, 360, generator=g)
    steps = torch.rand(batch, 7, 360, generator=g)
    return words, steps


def test_models_map_inputs_to_seven_steps_of_360():
    words, steps = _inputs()
    mask = _mask([7, 3, 1])
    torch.manual_seed(0)
    assert SpeakingModel(SMALL)(words, mask).shape == (3, 7, 360)
    assert ListeningModel(SMALL)(words, mask, steps, mask).shape == (3, 7, 360)
    assert SpeakingModel.KIND == "speaking" and ListeningModel.KIND == "listening"


def test_encoder_ignores_padding_and_matches_a_plain_lstm_on_the_valid_prefix():
    torch.manual_seed(0)
    encoder = TextEncoder(SMALL)
    words, _ = _inputs(2)
    mask = _mask([4, 7])
    h, c = encoder(words, mask)
    noisy = words.clone()
    noisy[0, 4:] = 100.0  # padding content must not matter
    h2, c2 = encoder(noisy, mask)
    assert torch.equal(h, h2) and torch.equal(c, c2)

    cell = encoder.layers[0]
    reference = torch.nn.LSTM(360, 16, batch_first=True)
    with torch.no_grad():
        for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
            getattr(reference, f"{name}_l0").copy_(getattr(cell, name))
        _, (h_ref, c_ref) = reference(words[:1, :4])
    torch.testing.assert_close(h[:, :1], h_ref, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(c[:, :1], c_ref, atol=1e-5, rtol=1e-5)


def test_a_window_without_words_gives_the_zero_text_state():
    torch.manual_seed(0)
    h, c = TextEncoder(SMALL)(torch.randn(2, 7, 360), _mask([0, 2]))
    assert torch.count_nonzero(h[:, 0]) == 0 and torch.count_nonzero(c[:, 0]) == 0
    assert torch.count_nonzero(h[:, 1]) > 0


def test_listening_fuses_the_two_encoder_states_by_addition():
    torch.manual_seed(0)
    model = ListeningModel(SMALL)
    words, steps = _inputs(2)
    mask = _mask([5, 2])
    seen = {}
    original = model.decoder.forward
    model.decoder.forward = lambda state: seen.setdefault("state", state) and original(state)
    model(words, mask, steps, mask)
    h_text, c_text = model.text_encoder(words, mask)
    h_keys, c_keys = model.keypoint_encoder(steps, mask)
    torch.testing.assert_close(seen["state"][0], h_text + h_keys)
    torch.testing.assert_close(seen["state"][1], c_text + c_keys)


def test_decoder_feeds_each_prediction_back_as_the_next_input():
    torch.manual_seed(0)
    decoder = KeypointDecoder(SMALL)
    inputs = []
    cell = decoder.lstm.cells[0]
    cell.register_forward_hook(lambda module, args, output: inputs.append(args[0].clone()))
    state = (torch.randn(1, 2, 16), torch.randn(1, 2, 16))
    out = decoder(state)
    assert out.shape == (2, 7, 360) and len(inputs) == 7
    assert torch.count_nonzero(inputs[0]) == 0  # the "go" input: only the state carries info
    for t in range(1, 7):
        torch.testing.assert_close(inputs[t], out[:, t - 1])


def test_generate_is_forward_in_eval_mode_without_autograd():
    torch.manual_seed(0)
    model = SpeakingModel(SMALL)
    words, _ = _inputs(1)
    mask = _mask([3])
    out = model.generate(words, mask)
    assert not out.requires_grad and not model.training
    torch.testing.assert_close(out, model(words, mask))


def test_config_rejects_non_positive_sizes_and_unknown_kinds():
    with pytest.raises(ValueError, match="hidden_size"):
        paper_sized(hidden_size=0)
    with pytest.raises(ValueError, match="unknown model kind"):
        build_model("dancing", SMALL)
    assert isinstance(build_model("listening", SMALL), ListeningModel)


def test_two_layer_models_work():
    torch.manual_seed(0)
    model = ListeningModel(paper_sized(hidden_size=8, num_layers=2))
    words, steps = _inputs(2)
    mask = _mask([7, 2])
    assert model(words, mask, steps, mask).shape == (2, 7, 360)


@pytest.mark.parametrize("kind", ["speaking", "listening"])
def test_a_tiny_dataset_is_overfit_to_near_zero_loss(kind):
    """The wiring can learn: 4 fixed samples are memorised."""
    torch.manual_seed(0)
    model = build_model(kind, paper_sized(hidden_size=32))
    words, steps = _inputs(4, seed=1)
    target = torch.rand(4, 7, 360, generator=torch.Generator().manual_seed(2)) * 0.5
    mask = _mask([7, 5, 3, 1])
    args = (words, mask) if kind == "speaking" else (words, mask, steps, mask)
    optimizer = torch.optim.Adam(model.parameters(), lr=0.01)
    first = None
    for _ in range(400):
        loss = seq2seq_loss(model(*args), target, mask)
        first = first if first is not None else loss.item()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert loss.item() < 0.03 * first, (first, loss.item())
