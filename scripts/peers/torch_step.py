"""PyTorch in Python, the peer of spade-train's step: the same network, weights, batch and loss.

Reads what `cargo bench -p spade-train --bench peers -- DIR` wrote, checks that this PyTorch
network computes the tch network's output from the same weights (max |difference| reported; the
run fails above 1e-4), then times the same optimiser step. Writes DIR/torch.json.

    python torch_step.py DIR [THREADS] [STEPS]
"""
import json
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import load_file


class Remover(nn.Module):
    def __init__(self, temporal, c=24, ch=12):
        super().__init__()
        conv = lambda cin, cout, s=1: nn.Conv2d(cin, cout, 3, stride=s, padding=1)
        self.temporal = temporal
        self.hfe1, self.hfe2, self.hfe3 = conv(3, ch), conv(ch, 2 * ch, 2), conv(2 * ch, 2 * ch)
        self.hfe4, self.hfe5 = conv(3 * ch, ch), conv(ch, 1)
        self.enc1, self.enc2, self.enc3 = conv(4, c), conv(c, 2 * c, 2), conv(2 * c, 4 * c, 2)
        self.lstm = nn.LSTM(4 * c, 2 * c, bidirectional=True) if temporal else None
        self.dec2, self.dec1, self.dec0 = conv(6 * c, 2 * c), conv(3 * c, c), conv(c, 3)
        self.gate1_feat, self.gate2_feat = conv(7, c), conv(c, c)
        self.gate1_gate, self.gate2_gate = conv(7, c), conv(c, c)
        self.out = conv(c, 3)

    def load_tch(self, path):
        w = load_file(path)
        sd = {}
        for k, v in w.items():
            if k.startswith("lstm."):
                name = k[len("lstm."):]
                rev = name.endswith("_reverse")
                base = name[: -len("_reverse")] if rev else name
                k = "lstm." + base + "_l0" + ("_reverse" if rev else "")
            sd[k] = v
        self.load_state_dict(sd, strict=True)

    def forward(self, x):
        if self.temporal:
            n, t = x.shape[:2]
            x = x.reshape(n * t, *x.shape[2:])
        else:
            n, t = x.shape[0], 1
        if getattr(self, "channels_last", False):
            x = x.contiguous(memory_format=torch.channels_last)
        up = lambda a: F.interpolate(a, scale_factor=2, mode="nearest")
        h1 = F.relu(self.hfe1(x))
        h2 = F.relu(self.hfe2(h1))
        h3 = F.relu(self.hfe3(h2))
        h4 = F.relu(self.hfe4(torch.cat([up(h3), h1], 1)))
        hmap = torch.sigmoid(self.hfe5(h4))
        e1 = F.relu(self.enc1(torch.cat([x, hmap], 1)))
        e2 = F.relu(self.enc2(e1))
        e3 = F.relu(self.enc3(e2))
        z = e3
        if self.lstm is not None:
            c, hh, ww = e3.shape[1:]
            seq = e3.reshape(n, t, c, hh * ww).permute(1, 0, 3, 2).reshape(t, n * hh * ww, c)
            y, _ = self.lstm(seq)
            z = e3 + y.reshape(t, n, hh * ww, c).permute(1, 0, 3, 2).reshape(n * t, c, hh, ww)
        d2 = F.relu(self.dec2(torch.cat([up(z), e2], 1)))
        d1 = F.relu(self.dec1(torch.cat([up(d2), e1], 1)))
        coarse = x + self.dec0(d1)
        g_in = torch.cat([x, hmap, coarse], 1)
        g1 = F.relu(self.gate1_feat(g_in)) * torch.sigmoid(self.gate1_gate(g_in))
        g2 = F.relu(self.gate2_feat(g1)) * torch.sigmoid(self.gate2_gate(g1))
        diffuse = x + hmap * self.out(g2)
        if self.temporal:
            return diffuse.reshape(n, t, 3, *x.shape[2:]), hmap.reshape(n, t, 1, *x.shape[2:])
        return diffuse, hmap


def loss(model, sp, df):
    """spade_train::fit::losses_with with the default weights (L1 1, highlight 0.5, BCE 0.2, TC 0.5)."""
    out, h = model(sp)
    cdim = 2 if model.temporal else 1
    d = sp - df
    r, g, b = d.chunk(3, cdim)
    mask = ((0.2126 * r + 0.7152 * g + 0.0722 * b) > 0.1).float()
    err = (out - df).abs()
    l1 = err.mean()
    hw = h.detach()
    hl = (err * hw).sum() / (hw.sum() * 3.0 + 1e-6)
    hc = h.clamp(1e-6, 1 - 1e-6)
    bce = -(mask * hc.log() + (1 - mask) * (1 - hc).log()).mean()
    total = l1 + 0.5 * hl + 0.2 * bce
    if model.temporal:
        dp = out[:, 1:] - out[:, :-1]
        dg = df[:, 1:] - df[:, :-1]
        total = total + 0.5 * (dp - dg).abs().mean()
    return total, out


def main():
    d = sys.argv[1]
    threads = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    steps = int(sys.argv[3]) if len(sys.argv) > 3 else 10
    torch.set_num_threads(threads)
    tch = json.load(open(f"{d}/tch.json"))
    report = {}
    for name in ["frame", "temporal"]:
        shape = tch[name]["shape"]
        read = lambda what: torch.from_numpy(np.fromfile(f"{d}/{name}.{what}.f32", dtype="<f4").reshape(shape))
        sp, df, want = read("specular"), read("diffuse"), read("out")
        model = Remover(name == "temporal")
        model.load_tch(f"{d}/{name}.init.safetensors")
        with torch.no_grad():
            got = model(sp)[0]
            loss0 = loss(model, sp, df)[0].item()
        diff = (got - want).abs().max().item()
        if diff > 1e-4:
            sys.exit(f"torch_step: the PyTorch {name} network differs from tch's by {diff} (same weights, same input)")
        init = {k: v.clone() for k, v in model.state_dict().items()}
        opt = torch.optim.Adam(model.parameters(), lr=2e-4, betas=(0.9, 0.999), weight_decay=1e-6)
        ms, phases = [], [[], [], []]
        for i in range(steps + 2):
            t0 = time.perf_counter()
            total, _ = loss(model, sp, df)
            t1 = time.perf_counter()
            opt.zero_grad()
            total.backward()
            t2 = time.perf_counter()
            opt.step()
            total.item()
            t3 = time.perf_counter()
            if i >= 2:
                ms.append((t3 - t0) * 1e3)
                for p, dt in zip(phases, [t1 - t0, t2 - t1, t3 - t2]):
                    p.append(dt * 1e3)
        ms.sort()
        fwd, bwd, adam = (sorted(p)[len(p) // 2] for p in phases)
        # The same step with the model channels-last (what spade-train does by default), from the
        # same initial weights with a fresh Adam.
        model.load_state_dict(init)
        model = model.to(memory_format=torch.channels_last)
        model.channels_last = True
        opt = torch.optim.Adam(model.parameters(), lr=2e-4, betas=(0.9, 0.999), weight_decay=1e-6)
        ms_cl = []
        for i in range(steps + 2):
            t0 = time.perf_counter()
            total, _ = loss(model, sp, df)
            opt.zero_grad()
            total.backward()
            opt.step()
            total.item()
            if i >= 2:
                ms_cl.append((time.perf_counter() - t0) * 1e3)
        ms_cl.sort()
        report[name] = {
            "max_abs_diff_vs_tch": diff,
            "loss0": loss0,
            "loss0_tch": tch[name]["loss0"],
            "step_ms_median": ms[len(ms) // 2],
            "step_ms_min": ms[0],
            "steps": steps,
            "threads": threads,
            "forward_ms_median": fwd,
            "backward_ms_median": bwd,
            "adam_ms_median": adam,
            "channels_last_step_ms_median": ms_cl[len(ms_cl) // 2],
            "parameters": sum(p.numel() for p in model.parameters()),
        }
        print(
            f"torch {name}: {ms[len(ms) // 2]:.1f} ms per step (median of {steps}); forward + loss {fwd:.1f}, "
            f"backward {bwd:.1f}, Adam {adam:.1f}; output vs tch {diff:.2e}; channels-last {ms_cl[len(ms_cl) // 2]:.1f} ms per step",
            file=sys.stderr,
        )
    report["torch_version"] = torch.__version__
    json.dump(report, open(f"{d}/torch.json", "w"), indent=2)


if __name__ == "__main__":
    main()
