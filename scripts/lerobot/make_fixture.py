#!/usr/bin/env python
"""Builds LeRobot 0.6.1's SmolVLA with random weights from a hand-written SmolVLM config (no
model hub: AutoConfig/AutoProcessor are replaced) and writes what flowgate's `smolvla` crate is
checked against:

  OUT/lerobot/   a LeRobot `save_pretrained` directory: config.json, model.safetensors, the
                 pre/post-processor pipelines (policy_preprocessor.json, ..._normalizer_processor
                 .safetensors, policy_postprocessor.json, ..._unnormalizer_processor.safetensors),
                 a tokenizer (tokenizer.json, tokenizer_config.json) and vlm_config.json (the
                 backbone's SmolVLMConfig, which LeRobot itself would take from the hub)
  OUT/fixture.safetensors   raw inputs, preprocessed inputs, fixed noise and the intermediates
                 (vision and connector outputs, prefix embeddings and masks, layer-0 K/V, the
                 prefix output, the Euler trajectory of x and v, v at a given (x_t, t) with and
                 without the cache, the flow-matching loss for given noise and time, the
                 unnormalised chunk)

Usage: .venv-lerobot/bin/python scripts/lerobot/make_fixture.py --out DIR [--variant tiny|small|default]
       [--weights-only] (the default variant is for the benchmark: ~1.8 GB, no fixture tensors)
Same arguments, same bytes (fixed seeds, one thread).
"""

import argparse
import json
import math
import os
import sys
from pathlib import Path

import torch

torch.set_num_threads(int(os.environ.get("FIXTURE_THREADS", "1")))

from safetensors.torch import save_file  # noqa: E402
from transformers import PreTrainedTokenizerFast, SmolVLMConfig  # noqa: E402

import lerobot.policies.smolvla.smolvlm_with_expert as swe  # noqa: E402
from lerobot.configs import FeatureType, PolicyFeature  # noqa: E402
from lerobot.policies.common.vla_utils import make_att_2d_masks  # noqa: E402
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig  # noqa: E402
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy  # noqa: E402
from lerobot.processor import (  # noqa: E402
    NewLineTaskProcessorStep,
    TokenizerProcessorStep,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)

VARIANTS = {
    # SmolVLM2-500M-Video-Instruct, written out (FACTS: text 960/32/15/5/64/2560/49280,
    # vision 768/12/12/3072/512/16, scale factor 4).
    "default": dict(
        text=dict(hidden_size=960, num_hidden_layers=32, num_attention_heads=15,
                  num_key_value_heads=5, head_dim=64, intermediate_size=2560,
                  vocab_size=49280, rms_norm_eps=1e-5),
        vision=dict(hidden_size=768, num_hidden_layers=12, num_attention_heads=12,
                    intermediate_size=3072, image_size=512, patch_size=16),
        scale_factor=4, policy=dict(), state_dim=8, action_dim=7,
    ),
    # The update benchmark's size on a small CPU: the full widths (text 960/15/5/64/2560, SigLIP
    # 768/12/3072/patch 16), 4 text layers kept and 4 expert layers, 2 SigLIP layers, 256² images
    # (16 tokens per image), a 4096-token vocabulary.
    "small": dict(
        text=dict(hidden_size=960, num_hidden_layers=4, num_attention_heads=15,
                  num_key_value_heads=5, head_dim=64, intermediate_size=2560,
                  vocab_size=4096, rms_norm_eps=1e-5),
        vision=dict(hidden_size=768, num_hidden_layers=2, num_attention_heads=12,
                    intermediate_size=3072, image_size=256, patch_size=16),
        scale_factor=4, policy=dict(resize_imgs_with_padding=(256, 256), num_vlm_layers=4), state_dim=8,
        action_dim=7,
    ),
    # crates/smolvla's SmolVlaConfig::tiny (keep the two in step).
    "tiny": dict(
        text=dict(hidden_size=64, num_hidden_layers=4, num_attention_heads=4,
                  num_key_value_heads=2, head_dim=16, intermediate_size=128,
                  vocab_size=96, rms_norm_eps=1e-5),
        vision=dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=2,
                    intermediate_size=64, image_size=64, patch_size=16),
        scale_factor=2,
        policy=dict(resize_imgs_with_padding=(64, 64), tokenizer_max_length=10, num_vlm_layers=2),
        state_dim=6, action_dim=7,
    ),
}

TASKS = ["pick up the red block", "open the top drawer and put the bowl inside it"]


def vlm_config(v):
    text = dict(v["text"], model_type="llama", tie_word_embeddings=False)
    vision = dict(v["vision"], layer_norm_eps=1e-6, hidden_act="gelu_pytorch_tanh")
    return SmolVLMConfig(text_config=text, vision_config=vision, scale_factor=v["scale_factor"],
                         tie_word_embeddings=False)


class _Tok:
    fake_image_token_id = 0
    global_image_token_id = 0


class _Processor:
    """Stands in for AutoProcessor: only the two special-token ids are ever read (and used only
    with add_image_special_tokens)."""

    tokenizer = _Tok()


def patch_hub(cfg):
    class _AutoConfig:
        @staticmethod
        def from_pretrained(_):
            return cfg

    class _AutoProcessor:
        @staticmethod
        def from_pretrained(_):
            return _Processor()

    swe.AutoConfig = _AutoConfig
    swe.AutoProcessor = _AutoProcessor


def make_tokenizer(vocab_size):
    """A small WordLevel tokenizer (words split on spaces, "\n" its own token), saved as the
    hub's tokenizer.json + tokenizer_config.json are."""
    from tokenizers import Regex, Tokenizer, models, pre_tokenizers

    words = sorted({w for t in TASKS for w in t.split()} | {"the", "a", "and", "place", "close"})
    specials = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<unk>", "\n"]
    vocab = {tok: i for i, tok in enumerate(specials + words)}
    assert len(vocab) <= vocab_size, (len(vocab), vocab_size)
    tk = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<unk>"))
    tk.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Split(Regex(r"[ \t]+"), behavior="removed"),
        pre_tokenizers.Split(Regex(r"\n"), behavior="isolated"),
    ])
    return PreTrainedTokenizerFast(tokenizer_object=tk, unk_token="<unk>", pad_token="<|im_end|>",
                                   eos_token="<|endoftext|>")


def reinit(policy, seed):
    """Draws every parameter again so that activations are O(1) (the modules' own 0.02-std init
    would make the parity checks weak): weights N(0, 1/fan_in), norms 1 + N(0, 0.1²), biases
    N(0, 0.1²)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in sorted(policy.named_parameters()):
            if p.ndim == 1:
                base = 1.0 if "norm" in name else 0.0
                p.copy_(base + 0.1 * torch.randn(p.shape, generator=g))
            else:
                fan_in = p[0].numel()
                p.copy_(torch.randn(p.shape, generator=g) / math.sqrt(fan_in))


def build(variant):
    v = VARIANTS[variant]
    cfg = vlm_config(v)
    patch_hub(cfg)
    features = {
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(v["state_dim"],)),
        "observation.images.top": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 48, 80)),
        "observation.images.wrist": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 96, 72)),
    }
    out = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(v["action_dim"],))}
    pc = SmolVLAConfig(input_features=features, output_features=out, device="cpu",
                       push_to_hub=False, **v["policy"])
    torch.manual_seed(0)
    policy = SmolVLAPolicy(pc)
    reinit(policy, 1)
    policy.eval()
    return policy, cfg, v


def processors(policy, stats, tokenizer):
    c = policy.config
    steps = make_default_policy_processor_steps(c, stats)
    tok = TokenizerProcessorStep(tokenizer=tokenizer, padding=c.pad_language_to,
                                 padding_side="right", max_length=c.tokenizer_max_length)
    inp = [steps.rename_observations, steps.add_batch_dim, NewLineTaskProcessorStep(), tok,
           steps.to_device, steps.normalize]
    return make_policy_processor_pipelines(input_steps=inp,
                                           output_steps=[steps.unnormalize, steps.to_cpu])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out")
    ap.add_argument("--variant", default="tiny", choices=sorted(VARIANTS))
    ap.add_argument("--weights-only", action="store_true")
    ap.add_argument("--load", metavar="DIR", help="check that LeRobot loads DIR and exit")
    a = ap.parse_args()
    if a.load:
        return check_load(Path(a.load))
    if not a.out:
        ap.error("--out is required")
    out = Path(a.out)
    d = out / "lerobot"
    d.mkdir(parents=True, exist_ok=True)
    policy, cfg, v = build(a.variant)
    g = torch.Generator().manual_seed(2)
    sd, ad = v["state_dim"], v["action_dim"]
    stats = {
        "observation.state": {"mean": torch.randn(sd, generator=g),
                              "std": 0.5 + torch.rand(sd, generator=g)},
        "action": {"mean": torch.randn(ad, generator=g), "std": 0.5 + torch.rand(ad, generator=g)},
    }
    tokenizer = make_tokenizer(cfg.text_config.vocab_size)
    pre, post = processors(policy, stats, tokenizer)
    policy.save_pretrained(d)
    pre.save_pretrained(d)
    post.save_pretrained(d)
    tokenizer.save_pretrained(d)
    (d / "vlm_config.json").write_text(json.dumps(cfg.to_dict(), indent=2, sort_keys=True) + "\n")
    if a.weights_only:
        return
    save_file(fixture(policy, pre, post, g, sd), out / "fixture.safetensors",
              metadata={"tasks": json.dumps(TASKS), "variant": a.variant})
    print(f"wrote {out}")


def check_load(d):
    """SmolVLAPolicy.from_pretrained(d) (backbone config from d/vlm_config.json), then every
    tensor of the loaded policy must equal d/model.safetensors under the same name."""
    from safetensors.torch import load_file

    raw = json.loads((d / "vlm_config.json").read_text())
    patch_hub(SmolVLMConfig(text_config=dict(raw["text_config"], model_type="llama",
                                             tie_word_embeddings=False),
                            vision_config=raw["vision_config"], scale_factor=raw["scale_factor"],
                            tie_word_embeddings=False))
    policy = SmolVLAPolicy.from_pretrained(d)
    want = load_file(d / "model.safetensors")
    got = policy.state_dict()
    assert sorted(got) == sorted(want), sorted(set(got) ^ set(want))
    for k, v in want.items():
        assert torch.equal(got[k].to(v.dtype), v), k
    print(f"LeRobot loaded {d}: {len(want)} tensors equal")


@torch.no_grad()
def fixture(policy, pre, post, g, sd):
    m = policy.model
    c = policy.config
    b = 2
    raw = {
        "observation.images.top": torch.rand(b, 3, 48, 80, generator=g),
        "observation.images.wrist": torch.rand(b, 3, 96, 72, generator=g),
        "observation.images.wrist_padding_mask": torch.tensor([True, False]),
        "observation.state": torch.randn(b, sd, generator=g) * 2.0,
        "task": list(TASKS),
    }
    batch = pre(dict(raw))
    images, img_masks = policy.prepare_images(batch)
    state = policy.prepare_state(batch)
    tokens = batch["observation.language.tokens"]
    lmask = batch["observation.language.attention_mask"]
    noise = torch.randn(b, c.chunk_size, c.max_action_dim, generator=g)
    f = {
        "image.top": raw["observation.images.top"],
        "image.wrist": raw["observation.images.wrist"],
        "image_mask.wrist": raw["observation.images.wrist_padding_mask"].to(torch.uint8),
        "state": raw["observation.state"],
        "in.image.0": images[0], "in.image.1": images[1],
        "in.image_mask.0": img_masks[0].to(torch.uint8),
        "in.image_mask.1": img_masks[1].to(torch.uint8),
        "in.lang_tokens": tokens, "in.lang_masks": lmask.to(torch.uint8),
        "in.state": state, "noise": noise,
    }
    vm = m.vlm_with_expert.get_vlm_model()
    f["vision.0"] = vm.vision_model(pixel_values=images[0]).last_hidden_state
    f["connector.0"] = m.vlm_with_expert.embed_image(images[0])
    embs, pads, atts = m.embed_prefix(images, img_masks, tokens, lmask, state=state)
    f["prefix.embs"], f["prefix.pad_masks"] = embs, pads.to(torch.uint8)
    f["prefix.att_masks"] = atts.to(torch.uint8)
    att2d = make_att_2d_masks(pads, atts)
    pos = torch.cumsum(pads, dim=1) - 1
    (prefix_out, _), kv = m.vlm_with_expert.forward(
        attention_mask=att2d, position_ids=pos, past_key_values=None,
        inputs_embeds=[embs, None], use_cache=True)
    f["prefix.out"] = prefix_out
    for i in (0, len(kv.layers) - 1):
        f[f"cache.{i}.k"] = kv.layers[i].keys.transpose(1, 2).contiguous()
        f[f"cache.{i}.v"] = kv.layers[i].values.transpose(1, 2).contiguous()

    # The Euler trajectory of sample_actions, recorded at each denoise_step.
    xs, vs = [], []
    step = m.denoise_step

    def record(**kw):
        out = step(**kw)
        xs.append(kw["x_t"].clone())
        vs.append(out.clone())
        return out

    m.denoise_step = record
    actions = m.sample_actions(images, img_masks, tokens, lmask, state, noise=noise)
    m.denoise_step = step
    f["traj.x"] = torch.stack(xs + [actions], dim=1)
    f["traj.v"] = torch.stack(vs, dim=1)
    f["actions"] = actions
    f["actions.unnormalized"] = post(actions[:, :, : c.action_feature.shape[0]])

    # v at a given (x_t, t): through a fresh cache, and through LeRobot's cache-less forward.
    x_t = torch.randn(b, c.chunk_size, c.max_action_dim, generator=g)
    t = torch.tensor([0.73, 0.21])
    f["vel.x_t"], f["vel.t"] = x_t, t
    _, kv2 = m.vlm_with_expert.forward(attention_mask=att2d, position_ids=pos,
                                       past_key_values=None, inputs_embeds=[embs, None],
                                       use_cache=True)
    f["vel.v_cache"] = m.denoise_step(prefix_pad_masks=pads, past_key_values=kv2, x_t=x_t,
                                      timestep=t)
    s_embs, s_pads, s_atts = m.embed_suffix(x_t, t)
    pad_all = torch.cat([pads, s_pads], dim=1)
    att_all = torch.cat([atts, s_atts], dim=1)
    (_, s_out), _ = m.vlm_with_expert.forward(
        attention_mask=make_att_2d_masks(pad_all, att_all),
        position_ids=torch.cumsum(pad_all, dim=1) - 1, past_key_values=None,
        inputs_embeds=[embs, s_embs], use_cache=False)
    f["vel.v_nocache"] = m.action_out_proj(s_out[:, -c.chunk_size:].to(torch.float32))

    # The flow-matching loss for given actions, noise and time (VLAFlowMatching.forward).
    bc_a = torch.randn(b, c.chunk_size, c.max_action_dim, generator=g)
    bc_n = torch.randn(b, c.chunk_size, c.max_action_dim, generator=g)
    bc_t = torch.tensor([0.9, 0.35])
    f["bc.actions"], f["bc.noise"], f["bc.time"] = bc_a, bc_n, bc_t
    f["bc.losses"] = m.forward(images, img_masks, tokens, lmask, state, bc_a, bc_n, bc_t)
    return {k: val.contiguous() for k, val in f.items()}


if __name__ == "__main__":
    sys.exit(main())
