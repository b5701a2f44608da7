"""SAMMP against a straightforward PyTorch SAMMP (issue 26's baseline), in one run.

The straightforward model is the same network written the obvious way: ``nn.Conv1d``,
``nn.LSTM``, ``nn.MultiheadAttention``, an MLP decoder and a plain NLL formula by formula,
with the library model's weights copied in (its forecasts agree to float rounding: the
largest difference is printed). Timed, interleaved, best of ``--repeats``:

- one scene of each ``--vehicles`` count, without autograd (``torch.inference_mode``): the
  path of a ``Forecaster`` user or an online system;
- a training step (forward, NLL, backward, Adam) on ``--batch`` scenes of ``--step-vehicles``.

On 1 thread the clock is CPU time, on more the wall clock. Ratios are the straightforward
model's time over the library's (above 1: the library is faster).

  .venv/bin/python benchmarks/straightforward_model.py --threads 1 2 \
      --out benchmarks/results/straightforward.md
"""

from __future__ import annotations

import argparse
import copy
import math
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path

import torch
from report import write_report
from torch import nn

from sammp_ext.config import ModelConfig
from sammp_ext.losses import mixture_nll
from sammp_ext.mixture import RHO_LIMIT
from sammp_ext.models import SAMMP, build_model
from sammp_ext.models.features import point_features
from sammp_ext.models.frame import last_position
from sammp_ext.models.reference import torch_lstm


def _attention(fast: nn.Module) -> nn.MultiheadAttention:
    d = fast.qkv.in_features
    m = nn.MultiheadAttention(d, fast.heads, batch_first=True)
    with torch.no_grad():
        m.in_proj_weight.copy_(fast.qkv.weight)
        m.in_proj_bias.copy_(fast.qkv.bias)
        m.out_proj.weight.copy_(fast.out.weight)
        m.out_proj.bias.copy_(fast.out.bias)
    return m


class Straightforward(nn.Module):
    """The base SAMMP (world frame, summed means, direct sigmas) in plain torch modules, with
    the weights of ``fast``."""

    def __init__(self, fast: SAMMP) -> None:
        super().__init__()
        if fast.lane_encoder is not None or fast.frame != "world":
            raise SystemExit("the straightforward model is the base SAMMP in the world frame")
        self.n_pred = fast.n_pred
        self.scale_m, self.step_scale_m = fast.scale_m, fast.step_scale_m
        self.conv = copy.deepcopy(fast.encoder.conv)
        self.enc = torch_lstm(fast.encoder.lstm)
        self.att1 = _attention(fast.interactor)
        self.pred = torch_lstm(fast.predictor)
        assert fast.forecast_attention is not None
        self.att2 = _attention(fast.forecast_attention)
        self.dec = nn.Sequential(
            copy.deepcopy(fast.decoder.hidden), copy.deepcopy(fast.decoder.out)
        )
        self.n_mix, self.sigma_min = fast.decoder.n_mix, fast.decoder.sigma_min

    def forecast(
        self, hist: torch.Tensor, hist_mask: torch.Tensor, agent_mask: torch.Tensor
    ) -> torch.Tensor:
        """``(B, V, H, 2)``, ``(B, V, H)``, ``(B, V)`` -> ``(B, V, T, M, 6)`` mixtures."""
        t = self.n_pred
        b, v, h, _ = hist.shape
        valid = hist_mask & agent_mask[..., None]
        feats = point_features(
            hist.reshape(b * v, h, 2), valid.reshape(b * v, h), self.scale_m, self.step_scale_m
        )
        y = torch.relu(self.conv(nn.functional.pad(feats.transpose(1, 2), (2, 0))))
        _, (state, _) = self.enc(y.permute(2, 0, 1))
        x = state[-1].view(b, v, -1)
        pad = ~agent_mask
        x = x + self.att1(x, x, x, key_padding_mask=pad, need_weights=False)[0]
        seq, _ = self.pred(x.reshape(1, b * v, -1).expand(t, -1, -1))
        s = seq.view(t * b, v, -1)
        s = s + self.att2(s, s, s, key_padding_mask=pad.repeat(t, 1), need_weights=False)[0]
        o = self.dec(s).view(t, b, v, self.n_mix, 6).permute(1, 2, 0, 3, 4)
        origin = last_position(hist, valid)
        mean = origin[:, :, None, None] + self.scale_m * o[..., 0:2].cumsum(dim=2)
        sigma = (self.scale_m * torch.exp(o[..., 2:4] / 2)).clamp_min(self.sigma_min)
        rho = RHO_LIMIT * torch.tanh(o[..., 4:5])
        weight = torch.softmax(o[..., 5:6], -2)
        return torch.cat([mean, sigma, rho, weight], dim=-1)


def plain_nll(
    mix: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, sigma_min: float
) -> torch.Tensor:
    """The bivariate Gaussian mixture NLL written out, summed over the masked steps."""
    mu, s = mix[..., 0:2], mix[..., 2:4].clamp_min(sigma_min)
    rho, log_w = mix[..., 4].clamp(-RHO_LIMIT, RHO_LIMIT), torch.log(mix[..., 5])
    d = target.unsqueeze(-2) - mu
    zx, zy = d[..., 0] / s[..., 0], d[..., 1] / s[..., 1]
    om = 1 - rho**2
    nll_m = (0.5 * (zx**2 + zy**2 - 2 * rho * zx * zy) / om + math.log(2 * math.pi)
             + torch.log(s[..., 0] * s[..., 1] * torch.sqrt(om)))  # fmt: skip
    return (-torch.logsumexp(log_w - nll_m, -1) * mask).sum()


def _scene(b: int, v: int, h: int, t: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    hist = torch.cumsum(torch.randn(b, v, h, 2, generator=g), 2)
    hist = hist + torch.randn(b, v, 1, 2, generator=g) * 20
    return {
        "hist": hist,
        "hist_mask": torch.ones(b, v, h, dtype=torch.bool),
        "agent_mask": torch.ones(b, v, dtype=torch.bool),
        "fut": hist[:, :, -1:] + torch.cumsum(torch.randn(b, v, t, 2, generator=g), 2),
        "fut_mask": torch.ones(b, v, t, dtype=torch.bool),
    }


def _best(fns: dict[str, Callable[[], object]], repeats: int, threads: int) -> dict[str, float]:
    """Best time of each, interleaved (CPU time on one thread, wall clock on more)."""
    clock = time.process_time if threads == 1 else time.perf_counter
    for f in fns.values():
        f()
        f()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            start = clock()
            f()
            times[k].append(clock() - start)
    return {k: min(v) for k, v in times.items()}


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[1, 5, 30])
    ap.add_argument("--batch", type=int, default=64, help="training step: scenes")
    ap.add_argument("--step-vehicles", type=int, default=10, help="training step: vehicles")
    ap.add_argument("--history", type=int, default=16)
    ap.add_argument("--future", type=int, default=25)
    ap.add_argument("--feature-size", type=int, default=128, help="the paper's 128")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/straightforward.md"))
    args = ap.parse_args(argv)
    h, t = args.history, args.future
    torch.manual_seed(0)
    config = ModelConfig(feature_size=args.feature_size, decoder_hidden=args.feature_size)
    fast = build_model(config, n_pred=t)
    plain = Straightforward(fast)
    rows = [
        "| measure | threads | library [ms] | straightforward [ms] | straightforward / library |",
        "|---|---:|---:|---:|---:|",
    ]
    worst = 0.0
    for v in args.vehicles:
        scene = _scene(1, v, h, t, seed=v)
        inputs = (scene["hist"], scene["hist_mask"], scene["agent_mask"])
        with torch.inference_mode():
            fast.eval()
            plain.eval()
            worst = max(
                worst, float((fast.forecast(*inputs) - plain.forecast(*inputs)).abs().max())
            )
            for threads in args.threads:
                torch.set_num_threads(threads)
                calls = {
                    "lib": partial(fast.forecast, *inputs),
                    "plain": partial(plain.forecast, *inputs),
                }
                best = _best(calls, args.repeats, threads)
                rows.append(f"| one scene of {v} vehicles, no autograd | {threads} | "
                            f"{best['lib'] * 1e3:.2f} | {best['plain'] * 1e3:.2f} | "
                            f"{best['plain'] / best['lib']:.2f}x |")  # fmt: skip
    fast.train()
    plain.train()
    step = _scene(args.batch, args.step_vehicles, h, t, seed=0)
    opt_f = torch.optim.Adam(fast.parameters(), lr=1e-4)
    opt_p = torch.optim.Adam(plain.parameters(), lr=1e-4)
    n = step["fut_mask"].sum()

    def step_fast() -> None:
        mix = fast.forecast(step["hist"], step["hist_mask"], step["agent_mask"], log_weights=True)
        loss = mixture_nll(mix, step["fut"], step["fut_mask"], sigma_min=fast.decoder.sigma_min,
                           reduction="sum", log_weights=True)  # fmt: skip
        opt_f.zero_grad(set_to_none=True)
        (loss / n).backward()
        opt_f.step()

    def step_plain() -> None:
        mix = plain.forecast(step["hist"], step["hist_mask"], step["agent_mask"])
        loss = plain_nll(mix, step["fut"], step["fut_mask"], plain.sigma_min)
        opt_p.zero_grad(set_to_none=True)
        (loss / n).backward()
        opt_p.step()

    for threads in args.threads:
        torch.set_num_threads(threads)
        best = _best({"lib": step_fast, "plain": step_plain}, args.repeats, threads)
        rows.append(f"| training step, {args.batch} scenes x {args.step_vehicles} vehicles | "
                    f"{threads} | {best['lib'] * 1e3:.1f} | {best['plain'] * 1e3:.1f} | "
                    f"{best['plain'] / best['lib']:.2f}x |")  # fmt: skip
    body = "\n".join([
        f"Width {args.feature_size}, {h} history points, {t} future steps; best of "
        f"{args.repeats}, interleaved. The two models' forecasts differ by at most {worst:.1e} m.",
        "", *rows,
    ])  # fmt: skip
    write_report("straightforward_model.py", body, args.out, argv)


if __name__ == "__main__":
    main()
