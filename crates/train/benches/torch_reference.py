"""PyTorch reference of flowgate's policy computations, for `flowgate bench` (docs/benchmarks.md).

The same policy (weights read from flowgate's model file), the same batch and the same
algorithms as `crates/policy` and `crates/train/src/ppo.rs`: the PPO update (E epochs, each one
optimizer step over the buffer, gradients accumulated over micro-batches; the K denoising steps
of a stored chain replayed as one [b·K]-row pass, the prefix and time-embedding columns of the
first trunk layer computed once; π_old from epoch 0's forward), the batch-16 sampler (K steps one
after the other) and one iteration's policy compute (the rollout's sampler calls, then the
update). Each is timed in eager mode and under torch.compile, in the precision regimes asked for.

Usage (flowgate bench runs it; by hand: the directory flowgate bench --keep leaves):
    python torch_reference.py DIR            # reads DIR/bench.json, prints one JSON object
"""

import json
import math
import statistics
import sys
import time

import torch
import torch.nn.functional as F
from safetensors.torch import load_file


def fetch(tensors, name):
    if name not in tensors:
        raise SystemExit(f"torch_reference: tensor {name} missing from the model file")
    return tensors[name]


class Policy(torch.nn.Module):
    """flowgate's FlowPolicy at per-row σ (MLP velocity field, value head; the noise head's
    tensors are held but unused), functional over parameters named as in the model file
    ('.' → '__')."""

    def __init__(self, pc, tensors, kind):
        super().__init__()
        self.pc, self.kind = pc, kind
        for name, t in tensors.items():
            frozen = name.startswith(("instr.", "norm."))
            p = torch.nn.Parameter(t.to(kind).clone(), requires_grad=not frozen)
            self.register_parameter(name.replace(".", "__"), p)
        k = pc["denoise_steps"]
        self.times = [1.0 - i / k for i in range(k)]
        self.delta = 1.0 / k
        freqs = pc["time_freqs"]
        scales = []
        for i in range(freqs):
            frac = i / (freqs - 1) if freqs > 1 else 0.0
            period = 4e-3 * (4.0 / 4e-3) ** frac
            scales.append(2.0 * math.pi / period)
        self.register_buffer("scales", torch.tensor(scales, dtype=torch.float32).unsqueeze(0))
        self.register_buffer("t_grid", torch.tensor(self.times, dtype=torch.float64))
        self.coef = self._coefficient_columns()

    def p(self, name):
        return getattr(self, name.replace(".", "__"))

    def linear(self, x, name):
        return F.linear(x, self.p(name + ".weight"), self.p(name + ".bias"))

    def _coefficient_columns(self):
        d = self.delta

        def col(f):
            return torch.tensor([f(t) for t in self.times], dtype=torch.float32).unsqueeze(0)

        t_den = [1.0 - d if t >= 1.0 else t for t in self.times]
        scale = torch.tensor(
            [math.sqrt(t / (1.0 - td)) for t, td in zip(self.times, t_den)], dtype=torch.float32
        ).unsqueeze(0)
        return {
            "scale": scale,
            "t_next": col(lambda t: t - d),
            "s2": col(lambda t: -d / (2.0 * t)),
            "one_minus_t_next": col(lambda t: 1.0 - (t - d)),
            "one_minus_t": col(lambda t: 1.0 - t),
            "t_one_minus_t_next": col(lambda t: t * (1.0 - (t - d))),
        }

    def coefficients(self, sigma):
        c = self.coef
        s = sigma.float() * c["scale"]
        cc = s.square() * c["s2"] + c["t_next"]
        alpha = cc + c["one_minus_t_next"]
        beta = cc * c["one_minus_t"] - c["t_one_minus_t_next"]
        return alpha, beta, s * math.sqrt(self.delta)

    def prefix(self, obs, instr):
        k = self.kind
        o = ((obs.to(k) - self.p("norm.obs_mean")) / self.p("norm.obs_std")).float()
        x = torch.cat([o, instr.float()], 1).to(k)
        h = F.silu(self.linear(x, "obs.l0"))
        h = F.silu(self.linear(h, "obs.l1"))
        return h.float()

    def step_sigma(self, prefix, sigma_rows):
        # The bench samples at arm F's per-row σ (bench::export refuses a learned one); arm R's
        # transition (Euler mean, the noise head's per-element std) is not mirrored here.
        if sigma_rows is None:
            raise ValueError("the reference replays per-row σ only")
        return sigma_rows.float().unsqueeze(1).expand(prefix.shape[0], len(self.times))

    def condition(self, prefix):
        pc = self.pc
        cd, e = pc["chunk"] * pc["pad_dim"], 2 * pc["time_freqs"]
        w0 = self.p("trunk.l0.weight")
        per_row = F.linear(prefix.to(self.kind), w0[:, cd + e :], self.p("trunk.l0.bias"))
        arg = self.t_grid.float().unsqueeze(1) * self.scales
        temb = torch.cat([arg.sin(), arg.cos()], 1).to(self.kind)
        per_step = temb @ w0[:, cd : cd + e].t()
        return per_row, per_step

    def trunk(self, x, cond):
        pc = self.pc
        cd = pc["chunk"] * pc["pad_dim"]
        w0 = self.p("trunk.l0.weight")
        h = F.silu(torch.addmm(cond, x.reshape(x.shape[0], cd).to(self.kind), w0[:, :cd].t()))
        for i in range(1, pc["depth"]):
            h = F.silu(self.linear(h, f"trunk.l{i}"))
        return self.linear(h, "head").float().view(x.shape[0], pc["chunk"], pc["pad_dim"]), h

    def value(self, features):
        n = len(self.pc["value_hidden"])
        h = features.detach().to(self.kind)
        for i in range(n):
            h = F.silu(self.linear(h, f"value.l{i}"))
        return self.linear(h, f"value.l{n}").float().squeeze(1)

    def logp(self, nxt, mean, std):
        pc = self.pc
        h, d = pc["exec_steps"], pc["act_dim"]
        z = (nxt[..., :h, :d] - mean[..., :h, :d]) / std
        per = z.square() * -0.5 - std.log() - 0.5 * math.log(2.0 * math.pi)
        return per.sum(dim=(-2, -1))

    def evaluate(self, obs, instr, chain, sigma_rows):
        """One pass over all rows and all K steps (flowgate's FlowPolicy::evaluate)."""
        pc = self.pc
        b, k = obs.shape[0], len(self.times)
        prefix = self.prefix(obs, instr)
        sigma = self.step_sigma(prefix, sigma_rows)
        alpha, beta, std = self.coefficients(sigma)
        per_row, per_step = self.condition(prefix)
        cond = (per_row.unsqueeze(1) + per_step.unsqueeze(0)).reshape(b * k, -1)
        x = chain[:, :k]
        v, h = self.trunk(x.reshape(b * k, pc["chunk"], -1), cond)
        mean = v.view(b, k, pc["chunk"], -1) * beta[..., None, None] + x * alpha[..., None, None]
        lp = self.logp(chain[:, 1:], mean, std[..., None, None]).sum(1)
        feats = h.view(b, k, -1)[:, k - 1].float()
        return lp, self.value(feats)

    def sample(self, obs, instr, sigma_rows, noise):
        """The K steps one after the other (flowgate's FlowPolicy::sample on one block)."""
        k = len(self.times)
        prefix = self.prefix(obs, instr)
        sigma = self.step_sigma(prefix, sigma_rows)
        alpha, beta, std = self.coefficients(sigma)
        per_row, per_step = self.condition(prefix)
        cond = per_row.unsqueeze(0) + per_step.unsqueeze(1)
        x = noise[:, 0]
        states, means, h = [x], [], None
        for i in range(k):
            v, h = self.trunk(x, cond[i])
            mean = v * beta[:, i, None, None] + x * alpha[:, i, None, None]
            x = mean + std[:, i, None, None] * noise[:, i + 1]
            means.append(mean)
            states.append(x)
        chain = torch.stack(states, 1)
        lp = self.logp(chain[:, 1:], torch.stack(means, 1), std[..., None, None]).sum(1)
        return chain, lp, self.value(h.float())


def policy_loss(ratio, adv, clip, dual_clip):
    surr1 = ratio * adv
    surr2 = ratio.clamp(1.0 - clip, 1.0 + clip) * adv
    clipped = -torch.minimum(surr1, surr2)
    if dual_clip <= 0.0:
        return clipped
    dual = torch.minimum(clipped, adv * -dual_clip)
    return torch.where(adv < 0.0, dual, clipped)


def huber(x, delta):
    a = x.abs()
    return torch.where(a <= delta, x.square() * 0.5, (a - 0.5 * delta) * delta)


def value_loss(value, old, ret, clip, delta):
    unclipped = huber(value - ret, delta)
    if clip <= 0.0:
        return unclipped
    v_clipped = old + (value - old).clamp(-clip, clip)
    return torch.maximum(unclipped, huber(v_clipped - ret, delta))


class Update:
    """flowgate's ppo::update over one buffer, with AdamW on the actor and the critic."""

    def __init__(self, model, ppo, precision, evaluate):
        self.model, self.ppo, self.precision, self.evaluate = model, ppo, precision, evaluate
        named = dict(model.named_parameters())
        actor = [p for n, p in named.items() if n.startswith(("obs__", "trunk__", "head__", "noise__"))]
        critic = [p for n, p in named.items() if n.startswith("value__")]
        self.groups = []
        for params, lr in ((actor, ppo["actor_lr"]), (critic, ppo["critic_lr"])):
            masters = [p.detach().float().clone().requires_grad_(True) for p in params] if precision == "fp32-master" else params
            opt = torch.optim.AdamW(
                masters, lr=lr, betas=(ppo["beta1"], ppo["beta2"]), eps=ppo["adam_eps"],
                weight_decay=ppo["weight_decay"],
            )
            self.groups.append((params, masters, opt))

    def run(self, batch):
        ppo, s = self.ppo, batch["obs"].shape[0]
        mb = ppo["micro_batch"]
        adv = batch["advantages"]
        if ppo["normalize_advantages"]:
            std, mean = torch.std_mean(adv, unbiased=True)
            adv = (adv - mean) / (std + 1e-8)
        sigma = None if batch["learned_sigma"] else batch["sigma_rows"]
        old, kl_per_epoch, clip_per_epoch, losses = [], [], [], []
        for epoch in range(ppo["epochs"]):
            for params, _, _ in self.groups:
                for p in params:
                    if p.grad is not None:
                        p.grad.zero_()
            kl_sum, cf_sum, pl_sum, vl_sum = 0.0, 0.0, 0.0, 0.0
            for j, start in enumerate(range(0, s, mb)):
                sl = slice(start, min(start + mb, s))
                lp, value = self.evaluate(
                    batch["obs"][sl], batch["instr"][sl], batch["chain"][sl],
                    None if sigma is None else sigma[sl],
                )
                if epoch == 0:
                    old.append(lp.detach())
                log_ratio = lp - old[j]
                ratio = log_ratio.exp()
                pl = policy_loss(ratio, adv[sl], ppo["clip"], ppo["dual_clip"]).sum()
                vl = value_loss(
                    value, batch["old_value"][sl], batch["returns"][sl], ppo["value_clip"], ppo["huber_delta"]
                ).sum()
                plv, vlv = pl.item(), vl.item()
                ((pl + vl) / s).backward()
                with torch.no_grad():
                    kl_sum += ((ratio - 1.0) - log_ratio).sum().item()
                    cf_sum += (ratio - 1.0).abs().gt(ppo["clip"]).float().sum().item()
                pl_sum, vl_sum = pl_sum + plv, vl_sum + vlv
            for (params, masters, opt), max_norm in zip(
                self.groups, (ppo["actor_max_grad_norm"], ppo["critic_max_grad_norm"])
            ):
                if masters is not params:
                    for p, m in zip(params, masters):
                        m.grad = None if p.grad is None else p.grad.float()
                torch.nn.utils.clip_grad_norm_([m for m in masters if m.grad is not None], max_norm)
                opt.step()
                if masters is not params:
                    with torch.no_grad():
                        for p, m in zip(params, masters):
                            p.copy_(m.to(p.dtype))
            kl_per_epoch.append(kl_sum / s)
            clip_per_epoch.append(cf_sum / s)
            losses.append((pl_sum / s, vl_sum / s))
        return {
            "approx_kl_per_epoch": kl_per_epoch,
            "clip_frac_per_epoch": clip_per_epoch,
            "policy_loss": losses[-1][0],
            "value_loss": losses[-1][1],
        }


def timed(fn, reps, warmup=1):
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def matmul_gflops(kind, n=1024, reps=10):
    a = torch.randn(n, n).to(kind)
    b = torch.randn(n, n).to(kind)
    ts = timed(lambda: a @ b, reps, warmup=2)
    return 2.0 * n**3 / min(ts) / 1e9


def main():
    d = sys.argv[1]
    cfg = json.load(open(f"{d}/bench.json"))
    torch.set_num_threads(cfg["threads"])
    torch.manual_seed(0)
    tensors = load_file(f"{d}/model.safetensors")
    data = load_file(f"{d}/batch.safetensors")
    batch = {k: v for k, v in data.items() if not k.startswith("sample.")}
    batch["learned_sigma"] = cfg["learned_sigma"]
    smp = {k[len("sample."):]: v for k, v in data.items() if k.startswith("sample.")}
    pc, ppo, reps = cfg["policy"], cfg["ppo"], cfg["reps"]
    out = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "matmul_gflops": {"fp32": matmul_gflops(torch.float32), "bf16": matmul_gflops(torch.bfloat16)},
        "update": {},
        "sample": {},
        "iteration": {},
    }
    # Parity and FLOPs, fp32 eager, on the weights flowgate starts from.
    model = Policy(pc, tensors, torch.float32)
    n0 = min(ppo["micro_batch"], batch["obs"].shape[0])
    sig = None if cfg["learned_sigma"] else batch["sigma_rows"][:n0]
    with torch.no_grad():
        lp0, v0 = model.evaluate(batch["obs"][:n0], batch["instr"][:n0], batch["chain"][:n0], sig)
        s_sig = None if cfg["learned_sigma"] else smp["sigma_rows"]
        chain_s, lp_s, _ = model.sample(smp["obs"], smp["instr"], s_sig, smp["noise"])
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        stats = Update(model, ppo, "fp32", model.evaluate).run(batch)
    out["flops"] = {"update": fc.get_total_flops()}
    with torch.no_grad(), FlopCounterMode(display=False) as fc:
        model.sample(smp["obs"], smp["instr"], s_sig, smp["noise"])
    out["flops"]["sample"] = fc.get_total_flops()
    out["parity"] = {
        "first_micro_batch_logprob": lp0.tolist(),
        "first_micro_batch_value": v0.tolist(),
        "sample_chain": chain_s.flatten().tolist(),
        "sample_logprob": lp_s.tolist(),
        "update": stats,
    }
    kinds = {"fp32": torch.float32, "bf16-inplace": torch.bfloat16, "fp32-master": torch.bfloat16}
    compiled = set(cfg["compiled_phases"])

    def modes(phase):
        return ["eager", "compiled"] if phase in compiled else ["eager"]

    for precision in cfg["precisions"]:
        out["update"][precision] = {}
        for mode in modes("update"):
            model = Policy(pc, tensors, kinds[precision])
            ev = torch.compile(model.evaluate, dynamic=False) if mode == "compiled" else model.evaluate
            upd = Update(model, ppo, precision, ev)
            t0 = time.perf_counter()
            upd.run(batch)  # warm-up (and compilation)
            first = time.perf_counter() - t0
            ts = timed(lambda: upd.run(batch), reps, warmup=0)
            out["update"][precision][mode] = {"seconds": ts, "first_seconds": first}
    for mode in modes("sample"):
        model = Policy(pc, tensors, torch.float32)
        fn = torch.compile(model.sample, dynamic=False) if mode == "compiled" else model.sample
        with torch.no_grad():
            fn(smp["obs"], smp["instr"], s_sig, smp["noise"])
            calls = cfg["sample_calls"]

            def many():
                for _ in range(calls):
                    fn(smp["obs"], smp["instr"], s_sig, smp["noise"])

            ts = timed(many, reps)
        out["sample"][mode] = {"seconds_per_call": [t / calls for t in ts]}
        if mode == "compiled" and "iteration" not in compiled:
            continue
        # One iteration's policy compute: the rollout's sampler calls, then the update.
        ev = torch.compile(model.evaluate, dynamic=False) if mode == "compiled" else model.evaluate
        upd = Update(model, ppo, "fp32", ev)
        upd.run(batch)

        def iteration():
            with torch.no_grad():
                for _ in range(cfg["iteration_sample_calls"]):
                    fn(smp["obs"], smp["instr"], s_sig, smp["noise"])
            upd.run(batch)

        out["iteration"][mode] = {"seconds": timed(iteration, reps, warmup=0)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
