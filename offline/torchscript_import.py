"""Convert a legged_gym/unitree_rl_gym TorchScript policy into a single-file ONNX the runtime runs.

The exported TorchScript LSTM policies keep their hidden and cell state inside the module and update it
on every call, which ONNX cannot express. We rebuild the same network from the module's weights as plain
torch modules with the state as explicit inputs and outputs (h_in, c_in) -> (h_out, c_out), export it,
and embed the policy config in the ONNX metadata so ``gvhc run`` needs no YAML beside it.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
from torch import nn

from gvhc.runtime.errors import PolicyError
from gvhc.runtime.policy_config import METADATA_KEY, PolicyConfig

_ACTIVATIONS = {"ELU": nn.ELU, "ReLU": nn.ReLU, "Tanh": nn.Tanh, "LeakyReLU": nn.LeakyReLU, "Sigmoid": nn.Sigmoid}


class RecurrentPolicy(nn.Module):
    """LSTM memory then MLP actor; the recurrent state is explicit. obs (1, n_obs); h, c (layers, 1, hidden)."""

    def __init__(self, memory: nn.LSTM, actor: nn.Sequential) -> None:
        super().__init__()
        self.memory = memory
        self.actor = actor

    def forward(self, obs: torch.Tensor, h: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out, (h_new, c_new) = self.memory(obs.unsqueeze(0), (h, c))
        return self.actor(out.squeeze(0)), h_new, c_new


def _rebuild_actor(ts_actor: torch.jit.ScriptModule) -> nn.Sequential:
    layers: list[nn.Module] = []
    for name, child in ts_actor.named_children():
        kind = child.original_name
        if kind == "Linear":
            w, b = child.weight.detach(), child.bias.detach()
            lin = nn.Linear(w.shape[1], w.shape[0])
            lin.load_state_dict({"weight": w, "bias": b})
            layers.append(lin)
        elif kind in _ACTIVATIONS:
            kwargs = {"alpha": float(child.alpha)} if kind == "ELU" else {}
            layers.append(_ACTIVATIONS[kind](**kwargs))
        else:
            raise PolicyError(f"actor layer {name}: unsupported TorchScript module {kind!r}; "
                              f"supported: Linear, {', '.join(_ACTIVATIONS)}")
    return nn.Sequential(*layers)


def rebuild_recurrent_policy(pt_path: Path) -> RecurrentPolicy:
    """The TorchScript module's network as a stateless torch module (float32, eval mode)."""
    try:
        ts = torch.jit.load(str(pt_path), map_location="cpu")
    except Exception as e:  # torch raises RuntimeError/ValueError variants for non-TorchScript files
        raise PolicyError(f"{pt_path}: not a TorchScript module ({type(e).__name__}: {str(e)[:200]})") from None
    children = dict(ts.named_children())
    if "memory" not in children or "actor" not in children:
        raise PolicyError(f"{pt_path}: expected submodules 'memory' (LSTM) and 'actor'; found {sorted(children)}")
    mem = children["memory"]
    if mem.original_name != "LSTM":
        raise PolicyError(f"{pt_path}: memory is a {mem.original_name}, only LSTM is supported")
    sd = {k: v.detach() for k, v in mem.state_dict().items()}
    layers = sum(1 for k in sd if k.startswith("weight_ih_l"))
    hidden = sd["weight_hh_l0"].shape[1]
    lstm = nn.LSTM(input_size=sd["weight_ih_l0"].shape[1], hidden_size=hidden, num_layers=layers)
    lstm.load_state_dict(sd)
    net = RecurrentPolicy(lstm, _rebuild_actor(children["actor"]))
    return net.float().eval()


def import_torchscript(pt_path: str | Path, out_path: str | Path, cfg: PolicyConfig, *, opset: int = 17) -> Path:
    """Write ``out_path`` (.onnx, one file, no external data) with the config in its metadata."""
    import onnx

    pt_path, out_path = Path(pt_path), Path(out_path)
    if not pt_path.is_file():
        raise PolicyError(f"{pt_path}: file not found")
    net = rebuild_recurrent_policy(pt_path)
    lstm = net.memory
    n_obs = lstm.input_size
    if len(cfg.onnx.recurrent) != 2:
        raise PolicyError(f"{cfg.source}: an LSTM policy needs two recurrent tensors (h, c) in onnx.recurrent")
    shape = (lstm.num_layers, 1, lstm.hidden_size)
    for r in cfg.onnx.recurrent:
        if tuple(r.shape) != shape:
            raise PolicyError(f"{cfg.source}: onnx.recurrent {r.input}: shape {r.shape}, the LSTM has {list(shape)}")
    h_io, c_io = cfg.onnx.recurrent
    args = (torch.zeros(1, n_obs), torch.zeros(shape), torch.zeros(shape))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad(), warnings.catch_warnings():
        # the exporter warns about batch sizes (h and c are explicit, batch 1) and its own deprecation
        warnings.simplefilter("ignore")
        torch.onnx.export(
            net, args, str(out_path), dynamo=False, opset_version=opset,
            input_names=[cfg.onnx.obs_input, h_io.input, c_io.input],
            output_names=[cfg.onnx.action_output, h_io.output, c_io.output],
        )
    model = onnx.load(str(out_path))
    del model.metadata_props[:]
    for k, v in {METADATA_KEY: cfg.to_json(), "gvhc_source": pt_path.name}.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.checker.check_model(model)
    onnx.save_model(model, str(out_path), save_as_external_data=False)
    return out_path
