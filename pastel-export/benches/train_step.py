"""PyTorch reference of the burn model (`pastel-export/src/model.rs`) and its training step
(`train::step`), for a side-by-side with `cargo bench -p pastel-export --bench train_step`.
A benchmark only: CI does not run it, and nothing in the workspace imports it.

    /work/venv-torch/bin/python pastel-export/benches/train_step.py \
        [--threads N] [--steps N] [--model pastel|pact|both]

Prints one markdown row per model: trained parameters (asserted equal to burn's: PASTEL
1,318,406, PACT 807,046), tokens, optimiser steps/s at batch 64 and samples/s, timed over
`--steps` steps (default 10) after one warm-up step. `pastel-export/benches/compare_pytorch.sh`
runs burn's bench and this one back to back and prints the ratio.

The same model, op for op where PyTorch allows (d = 128, 4 decoder layers, 4 heads, dropout 0.1):

* pre-LN blocks (`x + attn(ln(x))`, `x + mlp(ln(x))`), one fused qkv Linear, attention written
  out (matmul, masked_fill with -1e4 as burn does, softmax, dropout on the weights, matmul; not
  `scaled_dot_product_attention`), MLP d -> 4d -> exact (erf) GELU -> d;
* learned per-token (93 or 62 positions) and per-timestep (31) position embeddings, tokens
  `[spec, s_t, a_t]` per step for PASTEL and `[s_t, a_t]` for PACT, causal mask;
* PASTEL's spec encoder: Linear(23 -> d) + learned position (64), dropout, 2 bidirectional blocks
  with the padding mask, LayerNorm, mean over the real tokens, Linear-GELU-Linear;
* PASTEL's cross-attention: the spec embedding the single query, the decoder's outputs (after
  ln_f) keys and values under a causal mask (the one query's scores expanded to (n, n), as
  burn does, so attention dropout draws per row), then LayerNorm(h + cross);
* action head at s_t, state head at a_t; loss MSE + MAE on normalised values over the masked
  steps t < T - 1, plus 0.1 * (1 - cos(spec embedding, mean cross output)) for PASTEL;
* AdamW(lr 1e-4, betas (0.9, 0.95), eps 1e-8, weight decay 0.01 on every trained tensor, as
  burn's AdamW), clip_grad_norm_(1.0) over all tensors together, train mode (dropout on),
  plain eager float32 on the CPU, no torch.compile. The loss and the gradient norm are read
  back each step and checked finite, as `train::step` does.

Inputs are synthetic, of the real shapes: batch 64, 31 steps, spec tokens of 23 features
(feature_len(6) = 12 numbers, then an 11-way one-hot kind), 27 real tokens for the first 22
sequences and 15 and 12 for the next 21 and 21 (the paper's three specs), padded to the batch's
longest (27), loss mask all ones. The work of a step does not depend on the values, so the
timings are the same for any data of these shapes. Weights follow burn's initialisation (GPT-2's
N(0, 0.02), residual projections scaled by 1/sqrt(2 * 4), zero biases, LayerNorm 1 and 0) but are
drawn from torch's generator, not burn's ChaCha8 stream: the weights differ, the work does not.

PyTorch install (only PyPI is reachable, not download.pytorch.org, so there is no CPU-only
wheel): `pip install torch --no-deps` plus its pure-Python dependencies does not import (torch
2.15.0+cu132's `__init__` preloads libcudart.so.13 / libcublasLt and fails without them). What
works is the default wheel with its CUDA packages, unused here (no GPU; torch.cuda.is_available()
is False):

    python3 -m venv /work/venv-torch && /work/venv-torch/bin/pip install torch numpy

Measured with torch 2.16.0+cu132 (the registry's newest on 2026-12-25; 2.15.0 before), Python 3.11.7;
the venv is 5.7 GB, nvidia-* and triton included.
"""

import argparse
import math
import sys
import time

import torch
from torch import nn
import torch.nn.functional as F

STATE_DIM, ACTION_DIM = 4, 2
KINDS = 11
SPEC_FEATURES = 6 + 6 + KINDS  # feature_len(CHANNELS.len() = 6) + KINDS = 23
MASKED = -1.0e4  # burn's masked score (exp(-1e4) is 0 in f32)
STD = 0.02

# burn's `model.num_params() - 12` (the untrained normalisation), from the burn bench's table.
BURN_PARAMS = {"pastel": 1_318_406, "pact": 807_046}


class Config:
    def __init__(self, spec):
        self.spec = spec
        self.d_model = 128
        self.n_layers = 4
        self.n_heads = 4
        self.encoder_layers = 2
        self.dropout = 0.1
        self.max_steps = 31
        self.max_spec_tokens = 64

    def tokens_per_step(self):
        return 3 if self.spec else 2


def linear(d_in, d_out, std):
    layer = nn.Linear(d_in, d_out)
    nn.init.normal_(layer.weight, 0.0, std)
    nn.init.zeros_(layer.bias)
    return layer


def residual_std(c):
    # As burn: the decoder's layer count, in the spec encoder's blocks too.
    return STD / math.sqrt(2.0 * max(c.n_layers, 1))


class Attention(nn.Module):
    def __init__(self, c):
        super().__init__()
        d = c.d_model
        self.qkv = linear(d, 3 * d, STD)
        self.proj = linear(d, d, residual_std(c))
        self.attn_drop = nn.Dropout(c.dropout)
        self.resid_drop = nn.Dropout(c.dropout)
        self.n_heads = c.n_heads

    def forward(self, x, mask):
        """x (b, n, d), mask broadcastable to (b, h, n, n), True where blocked."""
        b, n, d = x.shape
        h, dk = self.n_heads, d // self.n_heads
        qkv = self.qkv(x).reshape(b, n, 3, h, dk)
        q, k, v = (qkv[:, :, i].transpose(1, 2) for i in range(3))  # (b, h, n, dk)
        scores = (q @ k.transpose(-2, -1)) / math.sqrt(dk)
        weights = self.attn_drop(torch.softmax(scores.masked_fill(mask, MASKED), dim=-1))
        y = (weights @ v).transpose(1, 2).reshape(b, n, d)
        return self.resid_drop(self.proj(y))


class Mlp(nn.Module):
    def __init__(self, c):
        super().__init__()
        d = c.d_model
        self.fc = linear(d, 4 * d, STD)
        self.proj = linear(4 * d, d, residual_std(c))
        self.drop = nn.Dropout(c.dropout)

    def forward(self, x):
        return self.drop(self.proj(F.gelu(self.fc(x))))  # exact (erf) GELU


class Block(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.ln_1 = nn.LayerNorm(c.d_model)  # eps 1e-5, as burn's default
        self.attn = Attention(c)
        self.ln_2 = nn.LayerNorm(c.d_model)
        self.mlp = Mlp(c)

    def forward(self, x, mask):
        x = x + self.attn(self.ln_1(x), mask)
        return x + self.mlp(self.ln_2(x))


class SpecEncoder(nn.Module):
    def __init__(self, c):
        super().__init__()
        d = c.d_model
        self.embed = linear(SPEC_FEATURES, d, STD)
        self.pos = nn.Parameter(torch.randn(c.max_spec_tokens, d) * STD)
        self.drop = nn.Dropout(c.dropout)
        self.blocks = nn.ModuleList(Block(c) for _ in range(c.encoder_layers))
        self.ln = nn.LayerNorm(d)
        self.fc = linear(d, d, STD)
        self.out = linear(d, d, STD)

    def forward(self, tokens, pad):
        """tokens (b, s, SPEC_FEATURES), pad (b, s) True on padding -> (b, d)."""
        b, s, _ = tokens.shape
        x = self.drop(self.embed(tokens) + self.pos[:s].unsqueeze(0))
        mask = pad.reshape(b, 1, 1, s)  # every query sees every real token
        for block in self.blocks:
            x = block(x, mask)
        x = self.ln(x)
        keep = (~pad).to(x.dtype)  # (b, s)
        count = keep.sum(1, keepdim=True).clamp_min(1.0)  # (b, 1)
        pooled = (x * keep.unsqueeze(-1)).sum(1) / count  # (b, d)
        return self.out(F.gelu(self.fc(pooled)))


class CrossAttention(nn.Module):
    def __init__(self, c):
        super().__init__()
        d = c.d_model
        self.query = linear(d, d, STD)
        self.kv = linear(d, 2 * d, STD)
        self.proj = linear(d, d, STD)
        self.attn_drop = nn.Dropout(c.dropout)
        self.resid_drop = nn.Dropout(c.dropout)
        self.n_heads = c.n_heads

    def forward(self, spec, x, causal):
        """spec (b, d), x (b, n, d) -> (b, n, d): output i attends to x[..=i]."""
        b, n, d = x.shape
        h, dk = self.n_heads, d // self.n_heads
        q = self.query(spec).reshape(b, h, 1, dk)
        kv = self.kv(x).reshape(b, n, 2, h, dk)
        k, v = (kv[:, :, i].transpose(1, 2) for i in range(2))  # (b, h, n, dk)
        scores = (q @ k.transpose(-2, -1)) / math.sqrt(dk)  # (b, h, 1, n)
        scores = scores.expand(b, h, n, n)  # one query, the same at every position
        weights = self.attn_drop(torch.softmax(scores.masked_fill(causal, MASKED), dim=-1))
        y = (weights @ v).transpose(1, 2).reshape(b, n, d)
        return self.resid_drop(self.proj(y))


class Model(nn.Module):
    def __init__(self, c):
        super().__init__()
        d = c.d_model
        self.c = c
        self.state_embed = linear(STATE_DIM, d, STD)
        self.action_embed = linear(ACTION_DIM, d, STD)
        self.pos_token = nn.Parameter(torch.randn(c.max_steps * c.tokens_per_step(), d) * STD)
        self.pos_step = nn.Parameter(torch.randn(c.max_steps, d) * STD)
        self.drop = nn.Dropout(c.dropout)
        self.blocks = nn.ModuleList(Block(c) for _ in range(c.n_layers))
        self.ln_f = nn.LayerNorm(d)
        if c.spec:
            self.spec_encoder = SpecEncoder(c)
            self.cross = CrossAttention(c)
            self.ln_cross = nn.LayerNorm(d)
        self.action_head = linear(d, ACTION_DIM, STD)
        self.state_head = linear(d, STATE_DIM, STD)
        # Untrained normalisation (burn: 12 parameters with require_grad false), the identity.
        self.register_buffer("state_mean", torch.zeros(STATE_DIM))
        self.register_buffer("state_scale", torch.ones(STATE_DIM))
        self.register_buffer("action_mean", torch.zeros(ACTION_DIM))
        self.register_buffer("action_scale", torch.ones(ACTION_DIM))

    def normalize_states(self, s):
        return (s - self.state_mean) / self.state_scale

    def normalize_actions(self, a):
        return (a - self.action_mean) / self.action_scale

    def forward(self, states, actions, spec_tokens, spec_pad):
        b, t, _ = states.shape
        k = self.c.tokens_per_step()
        n = t * k
        spec = self.spec_encoder(spec_tokens, spec_pad) if self.c.spec else None
        s = self.state_embed(self.normalize_states(states))  # (b, t, d)
        a = self.action_embed(self.normalize_actions(actions))  # (b, t, d)
        d = s.shape[-1]
        per_step = ([spec.unsqueeze(1).expand(b, t, d)] if spec is not None else []) + [s, a]
        x = torch.stack(per_step, dim=2).reshape(b, n, d)  # step-major
        pos_step = self.pos_step[:t].reshape(1, t, 1, d).expand(1, t, k, d).reshape(1, n, d)
        x = self.drop(x + self.pos_token[:n].unsqueeze(0) + pos_step)
        causal = torch.ones(n, n, dtype=torch.bool, device=x.device).triu(1)  # True above diag
        for block in self.blocks:
            x = block(x, causal)
        h = self.ln_f(x)
        cross = None
        if spec is not None:
            cross = self.cross(spec, h, causal)
            z = self.ln_cross(h + cross)
        else:
            z = h
        z = z.reshape(b, t, k, d)
        slot = 1 if self.c.spec else 0
        return self.action_head(z[:, :, slot]), self.state_head(z[:, :, slot + 1]), spec, cross

    def loss(self, states, actions, spec_tokens, spec_pad, mask, spec_weight=0.1):
        b, t, _ = states.shape
        action, next_state, spec, cross = self(states, actions, spec_tokens, spec_pad)
        m = t - 1
        weights = mask[:, :m].reshape(b, m, 1)
        count = weights.sum().clamp_min(1.0)
        err_a = action[:, :m] - self.normalize_actions(actions)[:, :m]
        err_s = next_state[:, :m] - self.normalize_states(states)[:, 1:]

        def term(e, dims):
            per_step = (e.pow(2) + e.abs()).sum(2, keepdim=True)  # (b, m, 1)
            return (per_step * weights).sum() / count / dims

        prediction = term(err_a, ACTION_DIM) + term(err_s, STATE_DIM)
        if spec is None:
            return prediction
        mean = cross.mean(1)  # (b, d)
        dot = (spec * mean).sum(1, keepdim=True)
        norms = spec.pow(2).sum(1, keepdim=True).sqrt() * mean.pow(2).sum(1, keepdim=True).sqrt()
        cos = dot / norms.clamp_min(1e-8)
        return prediction + spec_weight * (1.0 - cos).mean()


def synthetic_batch(b=64, t=31, gen=None):
    """Random inputs of the burn bench's shapes (see the module docstring)."""
    states = torch.randn(b, t, STATE_DIM, generator=gen)
    actions = torch.randn(b, t, ACTION_DIM, generator=gen)
    # A third of the batch each (22, 21, 21) with the paper's spec lengths: 27, 15, 12 tokens.
    lengths = [(27, 15, 12)[min(3 * i // b, 2)] for i in range(b)]
    s = max(lengths)
    spec = torch.zeros(b, s, SPEC_FEATURES)
    pad = torch.ones(b, s, dtype=torch.bool)
    fixed = SPEC_FEATURES - KINDS
    for i, length in enumerate(lengths):
        spec[i, :length, :fixed] = torch.rand(length, fixed, generator=gen)
        kinds = torch.randint(0, KINDS, (length,), generator=gen)
        spec[i, torch.arange(length), fixed + kinds] = 1.0
        pad[i, :length] = False
    mask = torch.ones(b, t)
    return states, actions, spec, pad, mask


def bench(name, steps, batch):
    torch.manual_seed(0)
    c = Config(spec=(name == "pastel"))
    model = Model(c).train()
    params = [p for p in model.parameters() if p.requires_grad]
    count = sum(p.numel() for p in params)
    print(f"{name}: {count} trained parameters (burn: {BURN_PARAMS[name]})", file=sys.stderr)
    assert count == BURN_PARAMS[name], (name, count, BURN_PARAMS[name])
    optim = torch.optim.AdamW(params, lr=1e-4, betas=(0.9, 0.95), eps=1e-8, weight_decay=0.01)

    def one():
        optim.zero_grad(set_to_none=True)
        loss = model.loss(*batch)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(params, 1.0)
        # burn's step reads the loss and the norm back and refuses non-finite ones.
        if not (math.isfinite(loss.item()) and math.isfinite(norm.item())):
            raise SystemExit(f"{name}: loss {loss.item()} or gradient norm {norm.item()}")
        optim.step()

    one()  # warm-up
    started = time.perf_counter()
    for _ in range(steps):
        one()
    rate = steps / (time.perf_counter() - started)
    tokens = 31 * c.tokens_per_step()
    b = batch[0].shape[0]
    label = "PASTEL" if c.spec else "PACT"
    print(f"| {label} | {count} | {tokens} | {rate:.2f} | {rate * b:.1f} |", flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=2, help="intra- and inter-op threads (2)")
    p.add_argument("--steps", type=int, default=10, help="timed steps after 1 warm-up (10)")
    p.add_argument("--model", choices=["pastel", "pact", "both"], default="both")
    args = p.parse_args()
    if args.threads < 1 or args.steps < 1:
        p.error("--threads and --steps must be at least 1")
    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(args.threads)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads "
        f"({torch.get_num_interop_threads()} inter-op), eager float32 CPU, "
        f"{args.steps} timed steps after 1 warm-up",
        file=sys.stderr,
    )
    batch = synthetic_batch(gen=torch.Generator().manual_seed(0))
    print("| model | parameters | tokens | steps/s (batch 64) | samples/s |")
    print("|---|---|---|---|---|")
    for name in ["pastel", "pact"] if args.model == "both" else [args.model]:
        bench(name, args.steps, batch)


if __name__ == "__main__":
    main()
