"""The in-process `transformers` backend of the Embodied-R1 planner, on a tiny random Qwen2.5-VL.

The model folder is built here from config (2 text layers of width 32, a 2-block vision tower, random
weights), with a byte-level BPE tokenizer (the 256 byte symbols, no merges, Qwen's special tokens),
Qwen2.5-VL's image and video processors and a small hand-written chat template. The planner loads it
by path through the backend's real code (`AutoProcessor` / `Qwen2_5_VLForConditionalGeneration`), from
the project's planner config, exactly as it would load `IffYuan/Embodied-R1-3B-v1`.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch
from tokenizers import pre_tokenizers
from tracepolicy.planners.embodied_r1 import EmbodiedR1Planner, resize_for_vlm
from tracepolicy.planners.embodied_r1_backends import (
    PlannerBackendError,
    TransformersBackend,
)
from tracepolicy.planners.registry import make_planner
from transformers import (
    Qwen2_5_VLConfig,
    Qwen2_5_VLForConditionalGeneration,
    Qwen2_5_VLProcessor,
    Qwen2TokenizerFast,
    Qwen2VLImageProcessor,
    Qwen2VLVideoProcessor,
)

SPECIAL = [
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|image_pad|>",
    "<|video_pad|>",
]
# Qwen-style chat turns; an image part becomes the vision span the processor expands.
CHAT_TEMPLATE = (
    "{% for message in messages %}<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}{{ message['content'] }}{% else %}"
    "{% for part in message['content'] %}"
    "{% if part['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif part['type'] == 'text' %}{{ part['text'] }}{% endif %}"
    "{% endfor %}{% endif %}<|im_end|>\n{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)
VLM_SIZE = 112  # 8 x 8 patches of 14 pixels -> 16 image tokens after the 2 x 2 merge
MAX_TOKENS = 16
FRAME = (np.random.default_rng(0).random((128, 128, 3)) * 255).astype(np.uint8)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tiny_qwen2_5_vl")
    vocab = {c: i for i, c in enumerate(sorted(pre_tokenizers.ByteLevel.alphabet()))}
    for token in SPECIAL:
        vocab[token] = len(vocab)
    tokenizer = Qwen2TokenizerFast(vocab=vocab, merges=[], additional_special_tokens=SPECIAL[1:])
    processor = Qwen2_5_VLProcessor(
        image_processor=Qwen2VLImageProcessor(),
        tokenizer=tokenizer,
        video_processor=Qwen2VLVideoProcessor(),
        chat_template=CHAT_TEMPLATE,
    )
    ids = {t: tokenizer.convert_tokens_to_ids(t) for t in SPECIAL}
    config = Qwen2_5_VLConfig(
        text_config=dict(
            vocab_size=len(tokenizer),
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=2,
            num_attention_heads=2,
            num_key_value_heads=1,
            max_position_embeddings=4096,
            # head_dim 16: the multimodal rotary sections (time, height, width) cover its 8 frequencies
            rope_parameters={
                "rope_type": "default",
                "rope_theta": 10000.0,
                "mrope_section": [2, 3, 3],
            },
            bos_token_id=ids["<|endoftext|>"],
            eos_token_id=ids["<|im_end|>"],
            pad_token_id=ids["<|endoftext|>"],
        ),
        vision_config=dict(
            depth=2,
            hidden_size=32,
            intermediate_size=64,
            num_heads=2,
            out_hidden_size=32,
            fullatt_block_indexes=[1],
            window_size=56,
        ),
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
    )
    torch.manual_seed(0)
    Qwen2_5_VLForConditionalGeneration(config).save_pretrained(folder)
    processor.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def planner(model_dir):
    # The project's planner config (configs/planner/embodied_r1.yaml) with the in-process backend.
    planner = make_planner(
        "embodied_r1",
        backend="transformers",
        model=str(model_dir),
        vlm_size=VLM_SIZE,
        max_tokens=MAX_TOKENS,
    )
    yield planner
    planner.close()


def test_the_backend_loads_the_folder_and_answers_a_prompt_with_an_image(planner):
    backend = planner.backend
    assert isinstance(planner, EmbodiedR1Planner) and isinstance(backend, TransformersBackend)
    assert backend.model.config.vision_config.depth == 2  # our tiny model, loaded by path
    assert backend.model.dtype == torch.bfloat16 and backend.timeout_s == 120.0  # config defaults
    assert planner.max_concurrency == 1
    image = resize_for_vlm(FRAME, planner.vlm_hw)
    prompt = planner.prompt("put the bowl on the plate")
    seen = []  # what the vision tower is given: the image, at the pinned size, once per answer
    hook = backend.model.model.visual.register_forward_hook(
        lambda module, args, kwargs, out: seen.append(kwargs["grid_thw"].tolist()), with_kwargs=True
    )
    try:
        answer = backend.generate(image, prompt)
    finally:
        hook.remove()
    assert seen == [[[1, VLM_SIZE // 14, VLM_SIZE // 14]]]
    assert isinstance(answer.text, str) and answer.text.strip()
    n = answer.usage["completion_tokens"]
    assert 1 <= n <= MAX_TOKENS and answer.finish_reason == (
        "length" if n == MAX_TOKENS else "stop"
    )
    assert backend.generate(image, prompt).text == answer.text  # greedy decoding


def test_an_unparseable_answer_is_a_failed_trace_not_a_crash(planner):
    trace = planner.plan(FRAME, "put the bowl on the plate")
    assert not trace.valid and trace.failure == "unparseable"
    assert (
        trace.raw
        == planner.backend.generate(
            resize_for_vlm(FRAME, planner.vlm_hw), planner.prompt("put the bowl on the plate")
        ).text
    )
    assert trace.meta["error"] and trace.meta["parse_stage"] == "none"
    assert trace.meta["vlm_size"] == [VLM_SIZE, VLM_SIZE] and trace.meta["policy_size"] == [
        128,
        128,
    ]
    assert 0 < trace.latency_s < planner.backend.timeout_s
    assert trace.points.shape == (8, 2)  # a failed trace still has the Trace shape


def test_a_slow_answer_is_a_timeout(planner, monkeypatch):
    monkeypatch.setattr(planner.backend, "timeout_s", 1e-3)
    trace = planner.plan(FRAME, "put the bowl on the plate")
    assert trace.failure == "timeout" and "timeout_s=0.001" in trace.meta["error"]


def test_an_image_the_processor_would_resize_is_an_error(planner):
    # 140 x 84 has another area than the pinned 112 x 112: the processor rescales it.
    with pytest.raises(PlannerBackendError, match="did not hold"):
        planner.backend.generate(FRAME[:84, :140].copy(), "put the bowl on the plate")


def test_settings_the_backend_does_not_know_are_rejected(model_dir):
    with pytest.raises(TypeError, match="unexpected settings \\['temprature'\\]"):
        TransformersBackend(model=str(model_dir), temprature=0.0)


def test_without_transformers_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "transformers", None)
    with pytest.raises(ImportError, match=r"pip install -e '\.\[vlm\]'"):
        EmbodiedR1Planner(backend="transformers")
