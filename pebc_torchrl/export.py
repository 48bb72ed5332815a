"""A trained policy outside this package: a ``torch.export`` program or an ONNX file of the greedy policy.

The exported function maps ``observation`` float32 [B, obs_dim] (any B) to

- ``scores`` float32 [B, K]: the head the algorithm acts on (the actor's logits; the Q-values of the
  value-based baselines; for the waypoint planner ``il_reg``, minus the squared distance of its plan to each
  prototype, up to a constant per state);
- ``action`` int64 [B]: ``argmax(scores)``, the vocabulary index the closed loop executes;
- ``trajectory`` float32 [B, T, 2]: that action's prototype, ego-frame waypoints 0.5 s apart (absent for a
  vocabulary of plain discrete actions, a dataset of your own: the policy's action is then the index).

Both files record the run's metadata (algorithm, testbed, K, T, obs_dim): ``torch.export`` in the
archive's extra files, ONNX in the model's ``metadata_props``. An ONNX file runs in onnxruntime alone::

    import numpy as np, onnxruntime as ort
    session = ort.InferenceSession("policy.onnx")
    scores, action, trajectory = session.run(None, {"observation": np.zeros((4, 100), np.float32)})

:class:`ExportedPolicy` wraps either file as a TorchRL policy (``observation`` -> ``action``, the
trajectory: it needs no vocabulary), so :func:`~pebc_torchrl.evaluation.evaluate` runs it in closed loop.

Examples:
    >>> import tempfile, torch
    >>> from pebc_torchrl import ActionVocabulary, MLPActorCritic
    >>> vocabulary = ActionVocabulary(torch.randn(5, 6, 2))
    >>> greedy = GreedyExport(MLPActorCritic(100, 5), vocabulary.prototypes)
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     path = save_export(greedy, f"{tmp}/policy.pt2", metadata={"algo": "pebc", "testbed": "v2"})
    ...     policy = ExportedPolicy(path)
    ...     out = policy.run(torch.randn(3, 100))
    >>> out["action"].shape, out["trajectory"].shape, policy.metadata["algo"]
    (torch.Size([3]), torch.Size([3, 6, 2]), 'pebc')
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import warnings
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from pebc_torchrl.envs.observation import RASTER_SIZE
from pebc_torchrl.training.greedy import GreedyExport, greedy_export, obs_dim_of

__all__ = ["FORMATS", "ExportedPolicy", "GreedyExport", "export_checkpoint", "greedy_export", "save_export"]

FORMATS = ("pt2", "onnx")
OUTPUT_NAMES = ("scores", "action", "trajectory")
_METADATA_FILE = "pebc_metadata.json"


@contextlib.contextmanager
def _quiet_registry():
    """Silences the ONNX exporter's registry while it runs: without torchvision it logs one warning per
    torchvision operator it skips, operators no policy here uses."""
    registry = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registry.level
    registry.setLevel(logging.ERROR)
    try:
        yield
    finally:
        registry.setLevel(level)


def _replace_atomically(write, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def save_export(
    greedy: GreedyExport, path: str | os.PathLike, *, format: str | None = None, metadata: dict | None = None
) -> Path:
    """Exports ``greedy`` with a dynamic batch dimension to ``path`` (``format`` from its suffix when None:
    ``.onnx`` -> ONNX, else ``torch.export``). Written to a temporary file, then renamed."""
    path = Path(path)
    format = format or ("onnx" if path.suffix == ".onnx" else "pt2")
    if format not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {format!r}")
    metadata = {key: str(value) for key, value in (metadata or {}).items()}
    obs_dim = int(metadata.get("obs_dim", 0)) or obs_dim_of(greedy)
    inputs = getattr(greedy, "inputs", ("observation",))
    example = tuple(
        torch.zeros(2, 3 * greedy.frame_stack, RASTER_SIZE, RASTER_SIZE, dtype=torch.uint8)
        if name == "pixels"
        else torch.zeros(2, obs_dim)
        for name in inputs
    )
    batch = torch.export.Dim("batch", min=1)
    dynamic = (tuple({0: batch} for _ in inputs),)  # GreedyExport.forward(*inputs): one varargs tuple
    greedy = greedy.eval()
    if format == "pt2":
        with torch.no_grad():
            program = torch.export.export(greedy, example, dynamic_shapes=dynamic)
        return _replace_atomically(
            lambda tmp: torch.export.save(program, tmp, extra_files={_METADATA_FILE: json.dumps(metadata)}), path
        )

    def write_onnx(tmp: Path) -> None:
        import onnx

        with torch.no_grad(), warnings.catch_warnings(), _quiet_registry():
            warnings.simplefilter("ignore", FutureWarning)  # the exporter's own use of a deprecated pytree API
            # a pixel policy's two inputs share the batch axis: the exporter says it names it once
            warnings.filterwarnings("ignore", message="# The axis name: batch will not be used")
            torch.onnx.export(
                greedy,
                example,
                str(tmp),
                dynamo=True,
                input_names=list(inputs),
                output_names=list(OUTPUT_NAMES[: 3 if greedy.trajectories else 2]),
                dynamic_shapes=dynamic,
                verbose=False,
            )
        model = onnx.load(str(tmp))
        for key, value in metadata.items():
            model.metadata_props.add(key=key, value=value)
        onnx.save(model, str(tmp))  # one self-contained file (the weights inline)

    return _replace_atomically(write_onnx, path)


def export_checkpoint(checkpoint: str | os.PathLike, out: str | os.PathLike, format: str | None = None) -> Path:
    """Exports a training checkpoint's greedy policy to ``out`` (see :func:`save_export`)."""
    greedy, metadata = greedy_export(checkpoint)
    return save_export(greedy, out, format=format, metadata=metadata)


class ExportedPolicy(TensorDictModuleBase):
    """A TorchRL policy (``observation`` -> ``action``) running an exported file: a ``torch.export``
    archive (``.pt2``) or an ONNX model run by onnxruntime (``.onnx``). Its ``action`` is the chosen
    prototype's trajectory (``action_space = "waypoints"``), which the environment executes as it would the
    index; for a vocabulary of plain discrete actions (no trajectory output), the action index
    (``action_space = "vocabulary"``: a policy of a gymnasium task as TorchRL's envs take it).

    :meth:`run` returns the outputs as tensors; ``metadata`` is what the file recorded; ``testbed``
    (from it) lets :func:`~pebc_torchrl.evaluation.evaluate` refuse suites of another testbed.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        super().__init__()
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"no exported policy at {self.path}")
        self.out_keys = ["action"]
        if self.path.suffix == ".onnx":
            import onnxruntime

            self._session = onnxruntime.InferenceSession(str(self.path), providers=["CPUExecutionProvider"])
            self.metadata = dict(self._session.get_modelmeta().custom_metadata_map)
        else:
            extra = {_METADATA_FILE: ""}
            try:
                self._program = torch.export.load(self.path, extra_files=extra).module()
            except Exception as err:  # a truncated or foreign file: name it
                raise ValueError(f"{self.path} is not a torch.export archive ({type(err).__name__}: {err})") from None
            self._session = None
            self.metadata = json.loads(extra[_METADATA_FILE] or "{}")
        # a file of 0.3 has no "horizon" of 0 for a discrete vocabulary: its trajectories are [B, 0, 2] then
        self.action_space = "waypoints" if int(self.metadata.get("horizon", 1)) > 0 else "vocabulary"
        if self.metadata.get("testbed"):
            self.testbed = self.metadata["testbed"]
        self.world = self.metadata.get("world", "toy")
        # a pixel policy reads the raster stack beside the proprioception (a file of 0.3: the observation alone)
        self.in_keys = self.metadata.get("inputs", "observation").split(",")
        if "pixels" in self.in_keys:
            self.frame_stack = int(self.metadata["frame_stack"])  # evaluate() renders and stacks the rasters

    def run(self, observation: torch.Tensor, pixels: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """``{"scores", "action", "trajectory"}`` for ``observation`` [B, obs_dim] (and, for a pixel policy, the
        uint8 raster stack ``pixels`` [B, 3 * frame_stack, 32, 32])."""
        batch = observation.shape[:-1]
        given = {"observation": observation.reshape(-1, observation.shape[-1]).float()}
        if "pixels" in self.in_keys:
            if pixels is None or pixels.dtype != torch.uint8:
                raise ValueError(
                    f"{self.path} reads uint8 pixels [B, {3 * self.frame_stack}, 32, 32] beside the "
                    f"observation, got {None if pixels is None else pixels.dtype}"
                )
            given["pixels"] = pixels.reshape(-1, *pixels.shape[-3:])
        if self._session is not None:
            outputs = [
                torch.from_numpy(x)
                for x in self._session.run(None, {name: given[name].cpu().numpy() for name in self.in_keys})
            ]
        else:
            with torch.no_grad():
                outputs = self._program(*(given[name] for name in self.in_keys))
        return {
            name: value.reshape((*batch, *value.shape[1:])).to(observation.device)
            for name, value in zip(OUTPUT_NAMES, outputs)
        }

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self.run(tensordict.get("observation"), tensordict.get("pixels", None))
        tensordict.set("action", out["trajectory"] if self.action_space == "waypoints" else out["action"])
        return tensordict
