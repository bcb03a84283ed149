"""``agvmarl export``: a trained agent network as one file that runs without agvmarl.

The exported network is :class:`agvmarl.learn.networks.FlatAgentNetwork`, one greedy step of
the shared agent network over a flat batch of ``M`` agents (any mix of environments and
agents; ``M`` is free)::

    q, hidden_out = net(obs, hidden)
        obs         (M, *obs_shape)  float32   each agent's observation
        hidden      (M, rnn_hidden)  float32   its GRU state; zeros at an episode's start
        q           (M, n_actions)   float32   Q-values: act greedily over the valid actions
        hidden_out  (M, rnn_hidden)  float32   the GRU state to pass with the next step

A network trained with ``agent_id`` reads the batch as groups of ``n_agents``: row ``m`` is
agent ``m % n_agents``. :data:`FORMATS` lists the formats; each file carries its
:func:`signature` as JSON (TorchScript: the extra file ``agvmarl.json``; ONNX: the metadata
property ``agvmarl``). Torch is imported by the writers only, so the CLI can list the
formats cheaply.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agvmarl.errors import AgvmarlError, ConfigError

if TYPE_CHECKING:
    import torch

    from agvmarl.learn.networks import AgentNetwork

INPUT_NAMES = ("obs", "hidden")
OUTPUT_NAMES = ("q", "hidden_out")
METADATA_KEY = "agvmarl"  # TorchScript extra file agvmarl.json, ONNX metadata property


def signature(agent: AgentNetwork, algo: str, fmt: str) -> dict[str, Any]:
    """What an exported file holds (stored in it as JSON metadata)."""
    return {
        "format": fmt,
        "algo": algo,
        "inputs": {"obs": ["M", *agent.obs_shape], "hidden": ["M", agent.rnn_hidden]},
        "outputs": {"q": ["M", agent.n_actions], "hidden_out": ["M", agent.rnn_hidden]},
        "dtype": "float32",
        "obs_shape": list(agent.obs_shape),
        "rnn_hidden": agent.rnn_hidden,
        "n_actions": agent.n_actions,
        "n_agents": agent.n_agents,
        "agent_id": agent.agent_id,
        "hidden_at_episode_start": "zeros",
    }


def _example(agent: AgentNetwork) -> tuple[torch.Tensor, torch.Tensor]:
    """Inputs to trace with: the agents of two environments."""
    import torch

    m = 2 * (agent.n_agents if agent.agent_id else 1)
    return torch.rand(m, *agent.obs_shape), torch.zeros(m, agent.rnn_hidden)


def export_torchscript(agent: AgentNetwork, algo: str, out: Path) -> None:
    """Trace the flat network and save it with ``torch.jit.save``; ``torch.jit.load(out)``
    runs it (no agvmarl needed)."""
    import torch

    from agvmarl.learn.networks import FlatAgentNetwork

    flat = FlatAgentNetwork(agent).eval()
    meta = json.dumps(signature(agent, algo, "torchscript"))
    with torch.no_grad(), warnings.catch_warnings():
        # The tracer warns of the GRU's input-size checks, constants of the network; and
        # torch 2.13 marks TorchScript deprecated (it still loads with torch.jit.load).
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        traced = torch.jit.trace(flat, _example(agent))
        torch.jit.save(traced, str(out), _extra_files={f"{METADATA_KEY}.json": meta})


def export_onnx(agent: AgentNetwork, algo: str, out: Path) -> None:
    """Export the flat network to ONNX with ``M`` a dynamic axis; run it with e.g.
    onnxruntime. Needs the ``onnx`` package (``pip install 'agvmarl[export]'``)."""
    try:
        import onnx
    except ImportError:
        raise AgvmarlError(
            "--format onnx needs the onnx package: pip install 'agvmarl[export]'"
        ) from None
    import torch

    from agvmarl.learn.networks import FlatAgentNetwork

    flat = FlatAgentNetwork(agent).eval()
    with warnings.catch_warnings():
        # The TorchScript-based exporter (dynamo=False: needs onnx only, takes seconds) warns
        # that a GRU's initial state should be an input for other batch sizes: it is (hidden).
        warnings.filterwarnings("ignore", message=".*GRU.*", category=UserWarning)
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)  # as above
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        torch.onnx.export(
            flat,
            _example(agent),
            str(out),
            input_names=list(INPUT_NAMES),
            output_names=list(OUTPUT_NAMES),
            dynamic_axes={name: {0: "M"} for name in (*INPUT_NAMES, *OUTPUT_NAMES)},
            dynamo=False,
        )
    model = onnx.load(str(out))
    entry = model.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(signature(agent, algo, "onnx"))
    onnx.save(model, str(out))


# The export formats: name -> writer(agent network, algorithm name, file).
FORMATS: dict[str, Callable[[AgentNetwork, str, Path], None]] = {
    "torchscript": export_torchscript,
    "onnx": export_onnx,
}


def export(run_dir: str | Path, fmt: str, out: str | Path) -> dict[str, Any]:
    """Write the agent network of a learner's run directory to the file ``out`` in format
    ``fmt`` (one of :data:`FORMATS`); returns its :func:`signature`."""
    if fmt not in FORMATS:
        raise ConfigError(f"unknown export format {fmt!r}; known: {', '.join(FORMATS)}")
    out = Path(out)
    if out.is_dir():
        raise ConfigError(f"--out {out}: a folder; name the file to write")
    from agvmarl.learn.policy import load_model

    cfg, agent, _ = load_model(run_dir, "cpu")
    out.parent.mkdir(parents=True, exist_ok=True)
    FORMATS[fmt](agent.requires_grad_(False), cfg.algo, out)
    return signature(agent, cfg.algo, fmt)
