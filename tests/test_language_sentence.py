"""PolicyConfig.language="sentence" for real: a tiny random sentence-transformers model built on disk.

The encoder is a 2-layer BERT (hidden 32, random weights) with a WordPiece vocabulary made by hand
from the words of LIBERO instructions, plus mean pooling, saved as a sentence-transformers model folder:
the policy loads it by path through `SentenceTransformer(model_name)`, as it would a downloaded one.
"""

from __future__ import annotations

import shutil
import sys

import pytest
import torch
from sentence_transformers import SentenceTransformer
from sentence_transformers.sentence_transformer.modules import Pooling, Transformer
from test_policy_model import STATS, make_batch, tiny_config
from transformers import BertConfig, BertModel, BertTokenizer

from tracepolicy.policy import TracePolicy
from tracepolicy.policy import language as language_module
from tracepolicy.training.checkpoint import load_policy, save_checkpoint

# Real LIBERO instructions (goal, spatial, object, libero_10); two differ only in the landmark named.
INSTRUCTIONS = [
    "put the bowl on the plate",
    "open the top drawer and put the bowl inside",
    "pick up the black bowl next to the ramekin and place it on the plate",
    "pick up the black bowl next to the cookie box and place it on the plate",
    "pick up the alphabet soup and place it in the basket",
    "turn on the stove and put the moka pot on it",
]
WIDTH = 32


@pytest.fixture(scope="module")
def encoder_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("sentence_encoder")
    hf = root / "bert"
    hf.mkdir()
    words = sorted({w for s in INSTRUCTIONS for w in s.split()})
    tokens = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", *words]
    tokenizer = BertTokenizer(vocab={t: i for i, t in enumerate(tokens)})  # WordPiece, whole words
    torch.manual_seed(0)
    config = BertConfig(
        vocab_size=len(tokenizer),
        hidden_size=WIDTH,
        num_hidden_layers=2,
        num_attention_heads=2,
        intermediate_size=64,
        max_position_embeddings=64,
    )
    BertModel(config).save_pretrained(hf)
    tokenizer.save_pretrained(hf)
    transformer = Transformer(str(hf), max_seq_length=32)
    model = SentenceTransformer(modules=[transformer, Pooling(WIDTH, "mean")], device="cpu")
    out = root / "encoder"
    model.save(str(out))
    shutil.rmtree(hf)  # the sentence-transformers folder is self-contained
    return out


def sentence_config(model_dir, **overrides):
    return tiny_config(
        language="sentence", sentence_model=str(model_dir), instructions=INSTRUCTIONS, **overrides
    )


def batch_for(policy, instructions, seed=0):
    batch = make_batch(policy.cfg, len(instructions), seed=seed)
    batch["instruction"] = list(instructions)
    return batch


def predict(policy, batch, seed=7):
    return policy.predict_action_chunk(batch, generator=torch.Generator().manual_seed(seed))


def test_the_vocabulary_is_encoded_by_the_model_on_disk(encoder_dir):
    encoder = SentenceTransformer(str(encoder_dir), device="cpu")
    for text in INSTRUCTIONS:  # the hand-written vocabulary covers every word
        assert "[UNK]" not in encoder.tokenizer.tokenize(text)
    torch.manual_seed(0)
    policy = TracePolicy(sentence_config(encoder_dir), STATS)
    vectors = policy.language.sentence_vectors
    assert vectors.shape == (len(INSTRUCTIONS), WIDTH) and vectors.dtype == torch.float32
    expected = torch.as_tensor(encoder.encode(INSTRUCTIONS, convert_to_numpy=True))
    torch.testing.assert_close(vectors, expected, rtol=1e-5, atol=1e-6)
    assert torch.cdist(vectors, vectors).fill_diagonal_(1.0).min() > 1e-3  # all distinct
    # A buffer: saved with the weights, never trained; the projection after it is trained.
    assert "language.sentence_vectors" in policy.state_dict()
    assert "language.sentence_vectors" not in dict(policy.named_parameters())
    policy.compute_loss(batch_for(policy, INSTRUCTIONS[:2])).backward()
    assert policy.language.projection.weight.grad.abs().sum() > 0


def test_different_instructions_condition_different_actions(encoder_dir):
    torch.manual_seed(0)
    policy = TracePolicy(sentence_config(encoder_dir), STATS).eval()
    near = [INSTRUCTIONS[2], INSTRUCTIONS[3]]  # ramekin vs cookie box
    cond = policy.language(near, policy.device)
    assert cond.shape == (2, policy.cfg.condition_dim)
    assert (cond[0] - cond[1]).abs().max() > 1e-4
    base = batch_for(policy, [near[0], near[0]])
    other = dict(base, instruction=[near[0], near[1]])  # only the second sample's instruction
    a, b = predict(policy, base), predict(policy, other)
    assert torch.equal(a, predict(policy, base))  # seeded sampling is deterministic
    assert (a[1] - b[1]).abs().max() > 1e-4
    torch.testing.assert_close(a[0], b[0], rtol=0, atol=1e-6)  # the first sample did not change


@pytest.mark.parametrize("without", ["package", "model_files", "nothing"])
def test_checkpoint_evaluates_without_the_encoder(encoder_dir, tmp_path, monkeypatch, without):
    model_dir = tmp_path / "encoder"
    shutil.copytree(encoder_dir, model_dir)
    torch.manual_seed(0)
    policy = TracePolicy(sentence_config(model_dir), STATS).eval()
    batch = batch_for(policy, INSTRUCTIONS[:3])
    expected = predict(policy, batch)
    save_checkpoint(tmp_path / "run", 1, policy, {"train": {}, "env": {}}, STATS)

    if without != "nothing":
        shutil.rmtree(model_dir)
    if without == "package":  # as if sentence-transformers were not installed
        monkeypatch.setitem(sys.modules, "sentence_transformers", None)
    # Loading never asks the encoder (an unreachable hub id would otherwise cost minutes of retries).
    encoded = []
    real = language_module._sentence_embeddings
    monkeypatch.setattr(
        language_module, "_sentence_embeddings", lambda *a: encoded.append(a) or real(*a)
    )
    loaded = load_policy(tmp_path / "run")
    assert encoded == []
    assert loaded.cfg.language == "sentence" and loaded.cfg.sentence_model == str(model_dir)
    assert torch.equal(loaded.language.sentence_vectors, policy.language.sentence_vectors)
    assert torch.equal(predict(loaded, batch), expected)
    with pytest.raises(KeyError, match="not in the policy's vocabulary of 6 instructions"):
        loaded.language(["put the wine bottle on top of the cabinet"], loaded.device)


def test_a_fresh_policy_without_the_encoder_fails_on_use_with_what_to_do(tmp_path, monkeypatch):
    # No encoder model: it is neither on disk nor on a reachable hub.
    missing = tmp_path / "no_such_encoder"
    policy = TracePolicy(sentence_config(missing), STATS)
    with pytest.raises(OSError, match="could not be loaded, and no checkpoint supplied"):
        policy.compute_loss(batch_for(policy, INSTRUCTIONS[:2]))
    # No encoder package.
    monkeypatch.setitem(sys.modules, "sentence_transformers", None)
    policy = TracePolicy(sentence_config(missing), STATS)
    with pytest.raises(ImportError, match="pip install sentence-transformers"):
        predict(policy, batch_for(policy, INSTRUCTIONS[:2]))


def test_unknown_instruction_is_a_clear_error(encoder_dir):
    policy = TracePolicy(sentence_config(encoder_dir), STATS).eval()
    batch = batch_for(policy, [INSTRUCTIONS[0], "put the bowl on the stove"])
    with pytest.raises(
        KeyError, match="'put the bowl on the stove' is not in the policy's vocabulary"
    ):
        predict(policy, batch)
