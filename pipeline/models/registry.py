"""Trained models as MLflow models in the registry: the CM-VAE (camera frame -> latent and gate
pose) and the flying policy (camera frame -> command and its uncertainty, Algorithm 1).

Both are `mlflow.pyfunc` models from code (`pyfunc_models.py` is copied into the model and
builds them; nothing is unpickled): their artifacts are the same weights payloads as the runs'
`model/*.pt`, read in `load_context` with `weights_only=True`, and `settings.json` (the model
class and Algorithm 1's settings; an artifact rather than MLflow's model_config, which would
also be logged as run parameters). Every training registers a new
version under `REGISTERED[kind]` and moves the alias `<scale>-latest` to it, so
`models:/drone-racing-ensemble@default-latest` is the latest default-scale ensemble;
`pipeline.models.store.find_run` accepts such a URI wherever a run id is asked for.
"""

from __future__ import annotations

import importlib.metadata
import json
import tempfile
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import mlflow
import numpy as np
import torch
from mlflow.models import infer_signature
from mlflow.pyfunc.model import PythonModel
from mlflow.tracking import MlflowClient

from pipeline.data.dataset import images_to_tensor
from pipeline.data.normalisation import RangeNormaliser, physical_attitude
from pipeline.models.payloads import build_head, cmvae_from_payload
from pipeline.models.predictive import ModelSpec, PredictivePolicy, policy_for

REGISTERED = {
    "cmvae": "drone-racing-cmvae",
    "bc": "drone-racing-bc",
    "ensemble": "drone-racing-ensemble",
}
CODE = Path(__file__).with_name("pyfunc_models.py")
MODEL_NAME = "pyfunc"  # the logged model's name inside its run


def alias(scale: str) -> str:
    return f"{scale}-latest"


def _load(path: str) -> dict[str, Any]:
    return torch.load(path, map_location="cpu", weights_only=True)


def _frames(model_input: Any) -> torch.Tensor:
    """uint8 camera frames (B, H, W, 3), as the simulator renders them."""
    return torch.as_tensor(np.ascontiguousarray(model_input, dtype=np.uint8))


class CMVAEModel(PythonModel):
    """Frames -> q(z|x) (mu, logvar) and the predicted next-gate pose (r, theta, psi, phi), and
    the camera's roll and pitch (rad) from a CM-VAE trained with vae.decode_attitude."""

    def load_context(self, context) -> None:
        payload = _load(context.artifacts["cmvae"])
        self.model = cmvae_from_payload(payload)
        self.gate_ranges = RangeNormaliser(**payload["gate_ranges"])

    @torch.no_grad()
    def predict(
        self, context, model_input: np.ndarray, params: dict | None = None
    ) -> dict[str, np.ndarray]:
        mu, logvar = self.model.encode(images_to_tensor(_frames(model_input)))
        gate = self.gate_ranges.denormalise(self.model.gate_pose(mu))
        out = {"mu": mu.numpy(), "logvar": logvar.numpy(), "gate_pose": gate.numpy()}
        if self.model.decode_attitude:
            out["attitude"] = physical_attitude(self.model.attitude(mu)).numpy()
        return out


class FlyingPolicy(PythonModel):
    """Frames -> command (vx, vy, vz, yaw rate) and its predictive std (total, aleatoric,
    epistemic, input-induced), with N samples x M members from the model config.

    An ensemble registered with `caution` in its config also flies as its cautious variant
    (`params={"cautious": True}`: the command slowed where the members disagree, calibrated
    on the ensemble's validation frames, as `make cautious` flies BCE-UI5-cautious); both
    variants draw the same latent samples, so they differ only by that factor.
    """

    def load_context(self, context) -> None:
        config = json.loads(Path(context.artifacts["settings"]).read_text())
        encoder = cmvae_from_payload(_load(context.artifacts["cmvae"]))
        payload = _load(context.artifacts["policy"])
        spec = ModelSpec(config["name"], payload["kind"], config["samples"], config["members"])
        commands = RangeNormaliser(**payload["commands_range"])
        head = build_head(payload)
        self.seed = config["seed"]
        self.policies = {False: policy_for(encoder, head, spec, commands, config)}
        self.policies[False].reseed(self.seed)
        self.build_cautious: Callable[[], PredictivePolicy] | None = None
        if "caution" in config and "validation_inputs" in payload:
            # Built on the first cautious request: its calibration over the validation frames
            # (0.4 s at the default scale) is wasted on a load that never asks for it. Each
            # variant has its own generators, so building it later draws the same samples.
            self.build_cautious = partial(
                policy_for,
                encoder,
                head,
                replace(spec, cautious=True),
                commands,
                config,
                validation=payload["validation_inputs"],
            )

    def variant(self, cautious: bool) -> PredictivePolicy:
        """The plain policy, or the cautious one (built and seeded at its first request)."""
        if cautious not in self.policies and self.build_cautious is not None:
            self.policies[True] = self.build_cautious()
            self.policies[True].reseed(self.seed)
        if cautious not in self.policies:
            raise ValueError(
                "this policy has no cautious variant (only an ensemble registered with "
                "policy.caution has one); predict without params={'cautious': True}"
            )
        return self.policies[cautious]

    @torch.no_grad()
    def predict(
        self, context, model_input: np.ndarray, params: dict | None = None
    ) -> dict[str, np.ndarray]:
        cautious = bool((params or {}).get("cautious", False))
        action, total, aleatoric, epistemic, induced = self.variant(cautious)(
            _frames(model_input).movedim(-1, -3)
        )
        return {
            "command": action.numpy(),
            "std_total": total.numpy(),
            "std_aleatoric": aleatoric.numpy(),
            "std_epistemic": epistemic.numpy(),
            "std_input": induced.numpy(),
        }


class RegisteredModel(PythonModel):
    """What `pyfunc_models.py` builds: the model class named in its `settings.json`."""

    def load_context(self, context) -> None:
        settings = json.loads(Path(context.artifacts["settings"]).read_text())
        self.model = MODEL_CLASSES[settings["class"]]()
        self.model.load_context(context)

    def predict(
        self, context, model_input: np.ndarray, params: dict | None = None
    ) -> dict[str, np.ndarray]:
        return self.model.predict(context, model_input, params)


MODEL_CLASSES: dict[str, type[PythonModel]] = {
    "CMVAEModel": CMVAEModel,
    "FlyingPolicy": FlyingPolicy,
}


def requirements() -> list[str]:
    """The packages the model's code imports, pinned to this environment's versions."""
    names = ("pipeline", "torch", "mlflow", "numpy", "torchrl", "tensordict")
    return [f"{name}=={importlib.metadata.version(name)}" for name in names]


def log_and_register(
    kind: str,
    scale: str,
    payloads: dict[str, dict[str, Any]],
    model_class: str,
    image_size: tuple[int, int],
    settings: dict[str, Any] | None = None,
    params: dict[str, Any] | None = None,
) -> str:
    """Log `payloads` as a pyfunc model (MODEL_CLASSES[model_class] with `settings` as its
    model config; `params`, the predict-time parameters with their defaults, in its
    signature) of the active run, register it as REGISTERED[kind] and point `<scale>-latest`
    at the new version; returns the version."""
    example = np.zeros((1, *image_size, 3), dtype=np.uint8)
    # Building the networks (here and in MLflow's check of the input example) draws initial
    # weights from torch's global generator: the caller's random stream is left as it was.
    with torch.random.fork_rng(), tempfile.TemporaryDirectory() as scratch:
        files = {"settings": str(Path(scratch) / "settings.json")}
        Path(files["settings"]).write_text(json.dumps({"class": model_class, **(settings or {})}))
        for name, payload in payloads.items():
            files[name] = str(Path(scratch) / f"{name}.pt")
            torch.save(payload, files[name])
        model = RegisteredModel()  # its output on the example gives the signature
        model.load_context(SimpleNamespace(artifacts=files))
        output = model.predict(None, example)
        info = mlflow.pyfunc.log_model(
            name=MODEL_NAME,
            python_model=str(CODE),
            artifacts=files,
            signature=infer_signature(example, output, params),
            input_example=example,
            pip_requirements=requirements(),
            registered_model_name=REGISTERED[kind],
        )
    version = str(info.registered_model_version)
    MlflowClient().set_registered_model_alias(REGISTERED[kind], alias(scale), version)
    return version
