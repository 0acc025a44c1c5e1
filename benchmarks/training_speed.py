"""Training throughput: the CM-VAE (precision, decoder, Lightning against a plain loop) and the
policy ensemble (one vectorised step against a Python loop over members; cached latents against
encoding every batch)."""

from __future__ import annotations

import statistics
import time

import lightning as L
import torch
from torch.utils.data import DataLoader, TensorDataset

from benchmarks.timing import median_ms, median_ratio, take_turns
from pipeline.models import training
from pipeline.models.cmvae import CMVAE
from pipeline.models.policies import PolicyEnsemble, bc_mlp, gaussian_nll
from pipeline.models.vae_module import CMVAEModule


def _batches(steps: int, batch: int) -> DataLoader:
    g = torch.Generator().manual_seed(0)
    images = torch.randint(0, 255, (steps * batch, 64, 64, 3), dtype=torch.uint8, generator=g)
    gates = torch.rand(steps * batch, 4, generator=g) * torch.tensor([10.0, 1.0, 1.0, 1.0])
    roll_pitch = (torch.rand(steps * batch, 2, generator=g) - 0.5) * 0.6  # rad, the attitude target
    return DataLoader(
        TensorDataset(images, gates, roll_pitch), batch_size=batch, shuffle=True, drop_last=True
    )


def plain_loop(module: CMVAEModule, loader: DataLoader, bf16: bool) -> tuple[float, float]:
    """Images/s and the fraction of step time spent waiting for the next batch."""
    opt = training.adam(module.parameters(), module.lr)  # a schedule leaves the step as it is
    module.trainer = None  # a fit before this one left its trainer, whose loop `self.log` needs
    module.train()
    waited, start, images = 0.0, time.perf_counter(), 0
    it = iter(loader)
    while True:
        t = time.perf_counter()
        try:
            batch = next(it)
        except StopIteration:
            break
        waited += time.perf_counter() - t
        with torch.autocast("cpu", torch.bfloat16, enabled=bf16):
            loss = module.training_step(batch, 0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        images += len(batch[0])
    total = time.perf_counter() - start
    return images / total, waited / total


def lightning_fit(module: CMVAEModule, loader: DataLoader, bf16: bool) -> float:
    trainer = L.Trainer(
        max_epochs=1,
        accelerator="cpu",
        devices=1,
        precision="bf16-mixed" if bf16 else "32-true",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        limit_val_batches=0,
    )
    start = time.perf_counter()
    trainer.fit(module, loader)
    return len(loader) * loader.batch_size / (time.perf_counter() - start)


def plain_and_lightning_in_turns(
    module: CMVAEModule, loader: DataLoader, bf16: bool, repeats: int
) -> tuple[dict[str, list[float]], list[float]]:
    """Images/s of the plain loop and of Lightning's fit, taking turns (so that the machine's
    drift between them does not enter their ratio), and the plain loop's data-wait fractions."""
    waits: list[float] = []

    def plain() -> float:
        rate, waited = plain_loop(module, loader, bf16)
        waits.append(waited)
        return rate

    rates = take_turns(
        {"plain": plain, "lightning": lambda: lightning_fit(module, loader, bf16)}, repeats
    )
    return rates, waits


def vae(vae_cfg: dict, gate_ranges: dict, repeats: int = 3) -> dict[str, float]:
    """Images per second of the two decoders in fp32 and in bf16 with channels-last, and of the
    configured CM-VAE as `make train-vae` resolves it here (`vae.precision=auto`: bf16 only on
    hardware with bf16). On a CPU without bf16 its emulation runs ~10x slower, so there the
    reference decoder is not timed in bf16 (its ~8 minutes would only repeat what the light
    decoder's bf16 row already shows)."""
    out: dict[str, float] = {}
    L.seed_everything(0)
    bf16_hardware = training.auto_precision("auto") == "bf16-mixed"
    resolved = training.auto_precision(vae_cfg["precision"]) == "bf16-mixed"
    variants = {  # tag: (decoder, bf16, channels-last, steps of 64 images)
        "light_fp32": ("light", False, False, 40),
        "light_bf16_cl": ("light", True, True, 40),
        "reference_fp32": ("reference", False, False, 12),
        **({"reference_bf16_cl": ("reference", True, True, 12)} if bf16_hardware else {}),
        "default": (vae_cfg["decoder"], resolved, vae_cfg["channels_last"], 40),
    }
    for name, (decoder, bf16, channels_last, steps) in variants.items():
        cfg = {**vae_cfg, "decoder": decoder, "channels_last": channels_last}
        loader = _batches(steps, 64)
        module = CMVAEModule(cfg, gate_ranges)
        if channels_last:
            module = module.to(memory_format=torch.channels_last)
        plain_loop(module, _batches(3, 64), bf16)  # warm-up
        rates, waits = plain_and_lightning_in_turns(module, loader, bf16, repeats)
        tag = f"vae_{name}"
        out[f"{tag}_plain_img_per_s"] = statistics.median(rates["plain"])
        out[f"{tag}_lightning_img_per_s"] = statistics.median(rates["lightning"])
        out[f"{tag}_lightning_overhead"] = 1 - median_ratio(rates["lightning"], rates["plain"])
        out[f"{tag}_data_wait_fraction"] = statistics.median(waits)
    out["vae_default_is_bf16"] = float(resolved)
    out["vae_default_vs_fp32_reference"] = (
        out["vae_default_lightning_img_per_s"] / out["vae_reference_fp32_lightning_img_per_s"]
    )
    return out


def ensemble(members: int = 5, batch: int = 64) -> dict[str, float]:
    torch.manual_seed(0)
    z, target = torch.randn(batch, 10), torch.randn(batch, 4)
    vectorised = PolicyEnsemble(members, 10, [256, 16], 4, 1e-4)
    opt = training.adam(vectorised.parameters(), 1e-3)  # as PolicyModule trains
    separate = [bc_mlp(10, [256, 16], 8) for _ in range(members)]
    opts = [training.adam(m.parameters(), 1e-3) for m in separate]

    def step_vectorised():
        mean, var = vectorised(z)
        loss = gaussian_nll(mean, var, target).mean(dim=(1, 2)).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()

    def step_loop():
        for model, o in zip(separate, opts):
            out = model(z)
            var = torch.nn.functional.softplus(out[:, 4:]) + 1e-4
            loss = gaussian_nll(out[:, :4], var, target).mean()
            o.zero_grad()
            loss.backward()
            o.step()

    encoder = CMVAE(10, "light", "unconstrained").eval().requires_grad_(False)
    images = torch.randint(0, 255, (batch, 64, 64, 3), dtype=torch.uint8)
    mu, logvar = torch.randn(batch, 10), torch.randn(batch, 10)

    def latents_encoded():
        with torch.no_grad():
            m, lv = encoder.encode(images.permute(0, 3, 1, 2).float() / 127.5 - 1)
        return m + torch.randn_like(m) * (0.5 * lv).exp()

    def latents_cached():
        return mu + torch.randn_like(mu) * (0.5 * logvar).exp()

    steps = take_turns(
        {"vectorised": lambda: median_ms(step_vectorised), "loop": lambda: median_ms(step_loop)}, 5
    )
    enc, cached = median_ms(latents_encoded, 20), median_ms(latents_cached)
    return {
        "ensemble_step_vectorised_ms": statistics.median(steps["vectorised"]),
        "ensemble_step_loop_ms": statistics.median(steps["loop"]),
        "ensemble_vectorised_speedup": median_ratio(steps["loop"], steps["vectorised"]),
        "latents_encode_per_batch_ms": enc,
        "latents_cached_per_batch_ms": cached,
        "latents_cached_speedup": enc / cached,
    }
