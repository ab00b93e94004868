#!/usr/bin/env python
"""Runs a LeRobot directory that `flowgate policy export` wrote through LeRobot 0.6.1 itself:
`SmolVLAPolicy.from_pretrained(DIR)` (the backbone config from DIR/vlm_config.json: no hub),
its own pre/post-processor pipelines (`make_pre_post_processors(cfg, pretrained_path=DIR)`,
the tokenizer from DIR/tokenizer.json), `sample_actions` with the given noise, and writes the
tensors under the names `flowgate policy sample` writes, so the two can be compared by name.

Usage: .venv-lerobot/bin/python scripts/lerobot/check_export.py --dir DIR --inputs IN.safetensors
       --out OUT.safetensors
IN holds what `flowgate policy sample` reads: image.<camera> ([B,3,H,W] in [0,1]), state
([B,state_dim], raw), noise ([B,50,32]) and the `tasks` metadata (a JSON list of instructions).
"""

import argparse
import json
import os
import sys
from pathlib import Path

import torch

torch.set_num_threads(int(os.environ.get("FIXTURE_THREADS", "1")))

from safetensors import safe_open  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402
from transformers import AutoTokenizer, SmolVLMConfig  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import make_fixture  # noqa: E402  (its hub patch)
from lerobot.policies.factory import make_pre_post_processors  # noqa: E402
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy  # noqa: E402


def load_policy(d):
    raw = json.loads((d / "vlm_config.json").read_text())
    make_fixture.patch_hub(SmolVLMConfig(
        text_config=dict(raw["text_config"], model_type="llama", tie_word_embeddings=False),
        vision_config=raw["vision_config"], scale_factor=raw["scale_factor"],
        tie_word_embeddings=False))
    policy = SmolVLAPolicy.from_pretrained(d)
    policy.eval()
    return policy


@torch.no_grad()
def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", required=True)
    ap.add_argument("--inputs", required=True)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    d = Path(a.dir)
    policy = load_policy(d)
    pre, post = make_pre_post_processors(
        policy.config, pretrained_path=str(d),
        preprocessor_overrides={"tokenizer_processor": {"tokenizer": AutoTokenizer.from_pretrained(d)}})
    t = load_file(a.inputs)
    with safe_open(a.inputs, "pt") as f:
        tasks = json.loads(f.metadata()["tasks"])
    batch = {"observation.state": t["state"], "task": tasks}
    for key in t:
        if key.startswith("image."):
            batch["observation.images." + key[len("image."):]] = t[key]
    batch = pre(batch)
    images, img_masks = policy.prepare_images(batch)
    state = policy.prepare_state(batch)
    tokens = batch["observation.language.tokens"]
    lmask = batch["observation.language.attention_mask"]
    m = policy.model
    xs = []
    step = m.denoise_step

    def record(**kw):
        xs.append(kw["x_t"].clone())
        return step(**kw)

    m.denoise_step = record
    actions = m.sample_actions(images, img_masks, tokens, lmask, state, noise=t["noise"])
    m.denoise_step = step
    out = {"in.lang_tokens": tokens, "in.lang_masks": lmask.to(torch.uint8), "in.state": state,
           "traj.x": torch.stack(xs + [actions], dim=1), "actions": actions,
           "actions.unnormalized": post(actions[:, :, : policy.config.action_feature.shape[0]])}
    for i, (img, mk) in enumerate(zip(images, img_masks)):
        out[f"in.image.{i}"], out[f"in.image_mask.{i}"] = img, mk.to(torch.uint8)
    save_file({k: v.contiguous() for k, v in out.items()}, a.out)
    print(f"LeRobot ran {d}: {len(out)} tensors to {a.out}")


if __name__ == "__main__":
    sys.exit(main())
