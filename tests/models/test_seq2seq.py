"""The seq2seq models: shapes, masking, additive fusion, autoregressive decoding, learning."""

from __future__ import annotations

import pytest
import torch

from models import (
    KeypointDecoder,
    ListeningModel,
    Seq2SeqConfig,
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


@pytest.mark.parametrize("layers", [1, 2])
def test_an_encoder_continued_from_a_prefix_state_equals_the_whole_sequence(layers):
    torch.manual_seed(0)
    encoder = TextEncoder(paper_sized(hidden_size=16, num_layers=layers)).eval()
    words, _ = _inputs()
    mask = _mask([7, 5, 2])
    with torch.no_grad():
        h, c = encoder(words, mask)
        h_all, c_all = encoder.states(words, mask)
        assert h_all.shape == (7, layers, 3, 16)
        torch.testing.assert_close((h_all[-1], c_all[-1]), (h, c))
        # the first 3 elements, then the rest from their state (rows 2: all valid in the prefix)
        prefix = (h_all[2], c_all[2])
        rest = encoder.states(words[:, 3:], mask[:, 3:], prefix)
        torch.testing.assert_close((rest[0][-1], rest[1][-1]), (h, c))
        assert not torch.allclose(h_all[2], h)  # the rest changed the state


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
    model.decoder.forward = lambda state, *rest: (seen.setdefault("state", state)
                                                  and original(state, *rest))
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


ATTENTION = Seq2SeqConfig(word_dim=360, step_dim=360, max_steps=7, hidden_size=16,
                          attention=True)


def test_attention_reads_the_word_that_matters_and_ignores_padding():
    torch.manual_seed(0)
    model = SpeakingModel(ATTENTION)
    words, _ = _inputs(2)
    mask = _mask([3, 7])
    out = model(words, mask)
    assert out.shape == (2, 7, 360)
    padded = words.clone()
    padded[0, 3:] = 9.0  # padding never enters the encoder state nor the attention
    torch.testing.assert_close(model(padded, mask), out)
    decoder = model.decoder
    memory = torch.randn(2, 7, 16)
    h_top = memory[:, 2] * 10  # strongly aligned with word 3
    context = decoder._context(h_top, memory, torch.ones(2, 7, dtype=torch.bool))
    torch.testing.assert_close(context, memory[:, 2], atol=1e-3, rtol=0)
    no_words = decoder._context(h_top, memory, torch.zeros(2, 7, dtype=torch.bool))
    assert torch.count_nonzero(no_words) == 0  # a window without words: zero context
    listening = ListeningModel(ATTENTION)
    assert listening(words, mask, torch.rand(2, 7, 360), mask).shape == (2, 7, 360)


def test_scheduled_sampling_feeds_the_true_previous_step_where_the_teacher_says_so():
    torch.manual_seed(0)
    decoder = KeypointDecoder(SMALL)
    inputs = []
    decoder.lstm.cells[0].register_forward_hook(
        lambda module, args, output: inputs.append(args[0].clone()))
    state = (torch.randn(1, 2, 16), torch.randn(1, 2, 16))
    targets = torch.rand(2, 7, 360)
    teacher = torch.zeros(2, 7, dtype=torch.bool)
    teacher[0, 3] = True  # sample 0, step 4 gets the true step 3
    out = decoder(state, targets=targets, teacher=teacher)
    torch.testing.assert_close(inputs[3][0], targets[0, 2])
    torch.testing.assert_close(inputs[3][1], out[1, 2])  # the other sample runs free
    torch.testing.assert_close(inputs[4][0], out[0, 3])


def test_dropout_acts_in_training_only_and_the_paper_config_is_unchanged():
    config = Seq2SeqConfig(word_dim=360, step_dim=360, max_steps=7, hidden_size=16,
                           dropout=0.5)
    torch.manual_seed(0)
    model = SpeakingModel(config)
    words, _ = _inputs(2)
    mask = _mask([7, 7])
    model.eval()
    torch.testing.assert_close(model(words, mask), model(words, mask))
    model.train()
    assert not torch.equal(model(words, mask), model(words, mask))
    with pytest.raises(ValueError, match="dropout"):
        Seq2SeqConfig(word_dim=360, step_dim=360, max_steps=7, dropout=1.0)
    paper = sum(p.numel() for p in SpeakingModel(paper_sized()).parameters())
    with_attention = sum(p.numel() for p in SpeakingModel(
        Seq2SeqConfig(word_dim=360, step_dim=360, max_steps=7, attention=True)).parameters())
    assert with_attention - paper == 4 * 360 * 360  # only the decoder's wider input


TIMED = Seq2SeqConfig(word_dim=360, step_dim=360, max_steps=7, hidden_size=16,
                      word_timing=True)


def test_word_timing_gives_each_step_the_words_spoken_in_it_and_the_next():
    from models.seq2seq import words_per_step

    words, _ = _inputs(2)
    mask = _mask([3, 2])
    steps = torch.tensor([[0, 0, 4, -1, -1, -1, -1], [6, 6, -1, -1, -1, -1, -1]])
    timed = words_per_step(words, mask, steps, 7)  # (B, 8, W)
    torch.testing.assert_close(timed[0, 0], (words[0, 0] + words[0, 1]) / 2)  # two in step 0
    torch.testing.assert_close(timed[0, 4], words[0, 2])
    assert torch.count_nonzero(timed[0, [1, 2, 3, 5, 6, 7]]) == 0
    torch.testing.assert_close(timed[1, 6], (words[1, 0] + words[1, 1]) / 2)
    assert torch.count_nonzero(timed[:, 7]) == 0  # the spare "next step" of the last step
    default = words_per_step(words, mask, None, 7)  # word i in step i (served models)
    torch.testing.assert_close(default[0, :3], words[0, :3])

    torch.manual_seed(0)
    model = SpeakingModel(TIMED)
    early, late = steps.clone(), steps.clone()
    late[0, 2] = 5  # the third word comes one step later
    a, b = model(words, mask, word_steps=early), model(words, mask, word_steps=late)
    torch.testing.assert_close(a[0, :3], b[0, :3])  # steps before 3 read steps <= 3 only
    assert not torch.allclose(a[0, 3:], b[0, 3:])
    torch.testing.assert_close(a[1], b[1])
    padded = words.clone()
    padded[0, 3:] = 9.0  # padding enters neither the encoder nor the step words
    torch.testing.assert_close(model(padded, mask, word_steps=early), a)
    torch.testing.assert_close(model.generate(words, mask, torch.arange(7).expand(2, 7)),
                               model.generate(words, mask))  # default: word i in step i
    paper = sum(p.numel() for p in SpeakingModel(SMALL).parameters())
    assert sum(p.numel() for p in model.parameters()) - paper == 4 * 16 * 2 * 360
    listening = ListeningModel(TIMED)
    assert listening(words, mask, torch.rand(2, 7, 360), mask,
                     word_steps=early).shape == (2, 7, 360)


def test_role_input_makes_each_roles_own_motion_and_defaults_to_role_0():
    config = Seq2SeqConfig(word_dim=360, step_dim=360, max_steps=7, hidden_size=16,
                           role_input=True)
    torch.manual_seed(0)
    model = SpeakingModel(config)
    words, _ = _inputs(2)
    mask = _mask([4, 4])
    host, guest = torch.tensor([0, 0]), torch.tensor([1, 1])
    out = model(words, mask, role=host)
    assert not torch.allclose(out, model(words, mask, role=guest))
    torch.testing.assert_close(model.generate(words, mask), model.generate(words, mask, role=host))
    paper = sum(p.numel() for p in SpeakingModel(SMALL).parameters())
    assert sum(p.numel() for p in model.parameters()) - paper == 4 * 16 * 2
    listening = ListeningModel(config)
    assert listening(words, mask, torch.rand(2, 7, 360), mask, role=guest).shape == (2, 7, 360)


ONSETS = Seq2SeqConfig(word_dim=360, step_dim=360, max_steps=7, hidden_size=16,
                       word_onsets=True)


def test_word_onsets_tell_each_step_in_which_frames_its_words_start_and_end():
    from models.seq2seq import onset_frames

    mask = _mask([3, 1])
    times = torch.full((2, 7, 2), -1.0)
    times[0, 0] = torch.tensor([2.0, 9.5])  # starts in frame 2 of step 0, ends in frame 9
    times[0, 1] = torch.tensor([11.4, 23.0])  # step 1 frame 1 -> step 2 frame 3
    times[0, 2] = torch.tensor([69.0, 75.0])  # ends after the window: only its start counts
    times[1, 0] = torch.tensor([-3.0, 4.0])  # started before the window
    flags = onset_frames(times, mask, 7, 10)  # (B, 8, 20)
    assert flags.shape == (2, 8, 20)
    starts, ends = flags[..., :10], flags[..., 10:]
    assert torch.nonzero(starts[0]).tolist() == [[0, 2], [1, 1], [6, 9]]
    assert torch.nonzero(ends[0]).tolist() == [[0, 9], [2, 3]]
    assert torch.nonzero(starts[1]).tolist() == [] and torch.nonzero(ends[1]).tolist() == [[0, 4]]
    assert torch.count_nonzero(flags[:, 7]) == 0  # the spare "next step" of the last step
    served = onset_frames(None, mask, 7, 10)  # word i fills step i
    assert torch.nonzero(served[0, :, :10]).tolist() == [[0, 0], [1, 0], [2, 0]]
    assert torch.nonzero(served[0, :, 10:]).tolist() == [[0, 9], [1, 9], [2, 9]]

    torch.manual_seed(0)
    words, _ = _inputs(2)
    model = SpeakingModel(ONSETS)
    later = times.clone()
    later[0, 1] = torch.tensor([11.4, 27.0])  # the second word ends 4 frames later, in step 2
    a, b = model(words, mask, word_times=times), model(words, mask, word_times=later)
    torch.testing.assert_close(a[0, :1], b[0, :1])  # step 0 reads steps 0 and 1 only
    assert not torch.allclose(a[0, 1:], b[0, 1:])
    torch.testing.assert_close(a[1], b[1])
    torch.testing.assert_close(model.generate(words, mask),
                               model.generate(words, mask, word_times=torch.stack(
                                   [torch.arange(7.0) * 10, torch.arange(7.0) * 10 + 9],
                                   dim=1).expand(2, 7, 2)))
    paper = sum(p.numel() for p in SpeakingModel(SMALL).parameters())
    assert sum(p.numel() for p in model.parameters()) - paper == 4 * 16 * 40
    assert ListeningModel(ONSETS)(words, mask, torch.rand(2, 7, 360), mask,
                                  word_times=times).shape == (2, 7, 360)
