#!/usr/bin/env python
"""LeRobot's side of `cargo bench -p smolvla --bench sample_actions`: times
`VLAFlowMatching.sample_actions` (eager PyTorch, no_grad) of the policy in DIR on the inputs the
Rust benchmark wrote, and writes the per-repetition seconds and the last chunk.

Usage: .venv-lerobot/bin/python scripts/lerobot/bench.py --dir DIR --inputs IN.safetensors
       --out OUT.safetensors --threads N --reps R --dtype fp32|bf16
--mode update: one PPO update of the stored chains in the inputs (see `update`).
bf16 is LeRobot's mixed setting: the VLM and the expert in bfloat16 (as `load_vlm_weights` loads
them), the small projections in fp32 (their fp32 inputs would not run against bf16 weights).
"""

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", required=True)
    ap.add_argument("--inputs", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--dtype", default="fp32", choices=["fp32", "bf16"])
    ap.add_argument("--mode", default="sample", choices=["sample", "update"])
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    sys.path.insert(0, str(Path(__file__).parent))
    import make_fixture as mf
    from safetensors.torch import load_file, save_file
    from transformers import SmolVLMConfig

    d = Path(a.dir)
    raw = json.loads((d / "vlm_config.json").read_text())
    mf.patch_hub(SmolVLMConfig(text_config=dict(raw["text_config"], model_type="llama",
                                                tie_word_embeddings=False),
                               vision_config=raw["vision_config"],
                               scale_factor=raw["scale_factor"], tie_word_embeddings=False))
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    policy = SmolVLAPolicy.from_pretrained(d).eval()
    m = policy.model
    if a.dtype == "bf16":
        m.vlm_with_expert.to(torch.bfloat16)
    x = load_file(a.inputs)
    images, masks = [x["image"]], [x["image_mask"].bool()]
    args = (images, masks, x["lang_tokens"], x["lang_masks"].bool(), x["state"])
    times = []
    if a.mode == "sample":
        with torch.no_grad():
            for _ in range(a.reps + 1):
                t0 = time.perf_counter()
                out = m.sample_actions(*args, noise=x["noise"])
                times.append(time.perf_counter() - t0)
    else:
        out = update(m, args, x, a.reps, times)
    save_file({"actions" if a.mode == "sample" else "logprob": out.float().contiguous()}, a.out,
              metadata={"seconds": json.dumps(times[1:]), "warmup": str(times[0])})


def update(m, args, x, reps, times):
    """One PPO update of the stored chains (`VlaPolicy::evaluate` + the clipped surrogate on the
    Rust side): the prefix once with gradients where parameters train, then for each of the K
    steps v(x_i, t_i) through the cache (LeRobot's `denoise_step`), the Flow-SDE mean
    alpha*x + beta*v with the coefficients the Rust side wrote, the Gaussian log-density of
    x_{i+1} over the executed slice, r = exp(log pi - log pi_old) with pi_old this forward,
    the clipped surrogate, one backward. Returns log pi of the chains."""
    from lerobot.policies.common.vla_utils import make_att_2d_masks

    chain, alpha, beta, std, adv = x["chain"], x["alpha"], x["beta"], x["std"], x["adv"]
    k = m.config.num_steps
    h, d = int(x["exec_steps"].item()), int(x["act_dim"].item())
    half_log_2pi = 0.5 * math.log(2 * math.pi)
    for _ in range(reps + 1):
        m.zero_grad(set_to_none=True)
        t0 = time.perf_counter()
        embs, pads, atts = m.embed_prefix(*args)
        att2d = make_att_2d_masks(pads, atts)
        pos = torch.cumsum(pads, dim=1) - 1
        _, kv = m.vlm_with_expert.forward(attention_mask=att2d, position_ids=pos,
                                          past_key_values=None, inputs_embeds=[embs, None],
                                          use_cache=True)
        logp = 0.0
        for i in range(k):
            xi = chain[:, i]
            t = torch.full((xi.shape[0],), 1.0 + i * (-1.0 / k))
            v = m.denoise_step(prefix_pad_masks=pads, past_key_values=kv, x_t=xi, timestep=t)
            col = lambda c: c[:, i].view(-1, 1, 1)
            mean = v.float() * col(beta) + xi * col(alpha)
            z = (chain[:, i + 1, :h, :d] - mean[:, :h, :d]) / col(std)
            per = z.square() * -0.5 - col(std).log() - half_log_2pi
            logp = logp + per.sum(dim=(1, 2))
        ratio = (logp - logp.detach()).exp()
        loss = -torch.minimum(ratio * adv, ratio.clamp(0.8, 1.2) * adv).mean()
        loss.backward()
        times.append(time.perf_counter() - t0)
    return logp.detach()


if __name__ == "__main__":
    sys.exit(main())
