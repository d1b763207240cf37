"""warpzone's trained networks in PyTorch.

This module owns reading a warpzone weights file and rebuilding, as a ``torch.nn.Module``,
the network its metadata describes, so that the module computes what warpzone's actors and
evaluators compute on the same observations. It needs ``torch`` and the ``safetensors`` pip
package, nothing from warpzone itself: copy the file anywhere.

Two files hold a network:

- exported weights (what the learner publishes to its actors and evaluators): the
  parameters under their own names, the model config JSON in the metadata key
  ``warpzone.model_config`` and the weights version in ``warpzone.version``;
- a learner checkpoint: the online network as ``online.*`` tensors (next to the target
  network and the optimiser state, which are not read), and the config at ``config.model``
  of the JSON record in ``warpzone.checkpoint``.

The networks are warpzone's ``ModelConfig`` (``policy/src/model/config.rs``): a conv or MLP
torso, then either a Q head (plain, dueling, noisy, C51 distributional, composing freely)
or PPO's actor-critic head. Parameter names are warpzone's (``torso.conv0.weight``,
``head.adv_out.bias``), so ``state_dict()`` round-trips with the file.

    import warpzone_model
    net = warpzone_model.load("weights.safetensors")   # or a checkpoint
    q = net(obs)              # obs: uint8 (N, stack, height, width) -> Q (N, actions)
    a = net.act(obs)          # greedy actions (N,)
    logits, value = ac(obs)   # an actor-critic instead: (N, actions) and (N,)

From the shell: ``python warpzone_model.py WEIGHTS`` prints the architecture and parameter
count; ``python warpzone_model.py --check FIXTURE WEIGHTS`` compares the outputs with ones
warpzone computed (the fixture holds ``obs`` and the expected ``q``, or ``logits`` and
``value``, optionally ``log_probs`` and ``actions``) and exits 0 when every output is within
1e-4 (warpzone's own test, ``policy/tests/python_model.rs``, runs it).
"""

import argparse
import json
import math
import os
import sys

import torch
import torch.nn.functional as F
from torch import nn

try:
    from safetensors import safe_open
except ImportError as e:  # pragma: no cover - depends on the environment
    raise ImportError(
        "warpzone_model needs the safetensors package: pip install safetensors"
    ) from e

__all__ = [
    "META_CHECKPOINT",
    "META_MODEL_CONFIG",
    "META_VERSION",
    "NoisyLinear",
    "WarpzoneActorCritic",
    "WarpzoneQNetwork",
    "build",
    "load",
    "model_config",
    "validate_config",
]

# Metadata keys, as policy/src/model/tensors.rs writes them.
META_MODEL_CONFIG = "warpzone.model_config"
META_VERSION = "warpzone.version"
META_CHECKPOINT = "warpzone.checkpoint"
# A checkpoint's online network; its target network and Adam moments sit beside it.
CHECKPOINT_PREFIX = "online."

# What --check accepts: warpzone and PyTorch run the same float32 arithmetic in a
# different order, which moves outputs by around 1e-6.
TOLERANCE = 1e-4


# --- the model config -------------------------------------------------------------------


def _fields(d, where, required, optional=(), strict=True):
    """Checks a JSON object's keys. warpzone's config structs refuse unknown fields, so an
    unknown one means a newer warpzone wrote the file, with a layer this module would
    silently leave out."""
    if not isinstance(d, dict):
        raise ValueError(f"model config: {where} is {d!r}, expected a JSON object")
    missing = [k for k in required if k not in d]
    if missing:
        raise ValueError(
            f"model config: {where} lacks {', '.join(missing)}: "
            "the file was not written by warpzone, or by a different version of it"
        )
    if strict:
        unknown = sorted(set(d) - set(required) - set(optional))
        if unknown:
            raise ValueError(
                f"model config: {where} has unknown field(s) {', '.join(unknown)}: "
                "the file was written by a newer warpzone; use the warpzone_model.py "
                "from that version"
            )


def _count(v, where, positive=True):
    # bool is an int in Python; JSON true is not a layer size.
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ValueError(f"model config: {where} is {v!r}, expected a whole number")
    if positive and v == 0:
        raise ValueError(f"model config: {where} is 0, must be positive")
    return v


def _number(v, where):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"model config: {where} is {v!r}, expected a finite number")
    return float(v)


def validate_config(config):
    """Checks a model config dict (the JSON warpzone stores) can be built, with the same
    rules as warpzone's ``ModelConfig::validate``; raises ``ValueError`` saying what is
    wrong. Returns the config."""
    _fields(config, "the config", ("obs", "num_actions", "torso", "head"))
    obs = config["obs"]
    # ObsShape, unlike the other structs, tolerates extra keys in warpzone too.
    _fields(obs, "obs", ("stack", "height", "width"), strict=False)
    for k in ("stack", "height", "width"):
        _count(obs[k], f"obs.{k}")
    _count(config["num_actions"], "num_actions")

    torso = config["torso"]
    if not isinstance(torso, dict) or "kind" not in torso:
        raise ValueError("model config: torso has no kind: expected kind = \"conv\" or \"mlp\"")
    kind = torso["kind"]
    if kind == "conv":
        _fields(torso, "torso (conv)", ("kind", "layers", "input_scale"))
        if not isinstance(torso["layers"], list):
            raise ValueError("model config: torso.layers must be a list of conv layers")
        for i, layer in enumerate(torso["layers"]):
            _fields(layer, f"torso.layers[{i}]", ("channels", "kernel", "stride"))
            for k in ("channels", "kernel", "stride"):
                _count(layer[k], f"torso.layers[{i}].{k}")
    elif kind == "mlp":
        _fields(torso, "torso (mlp)", ("kind", "hidden", "input_scale"))
        if not isinstance(torso["hidden"], list):
            raise ValueError("model config: torso.hidden must be a list of layer sizes")
        for i, h in enumerate(torso["hidden"]):
            _count(h, f"torso.hidden[{i}]")
    else:
        raise ValueError(
            f"model config: unknown torso kind {kind!r}: this module knows \"conv\" and "
            "\"mlp\"; use the warpzone_model.py of the warpzone version that wrote the file"
        )
    _number(torso["input_scale"], "torso.input_scale")
    feature_dim(config)  # refuses conv layers that do not fit the frame

    head = config["head"]
    # noisy, distributional and actor_critic may be absent (serde reads them as None/false).
    _fields(head, "head", ("hidden", "dueling"), ("noisy", "distributional", "actor_critic"))
    _count(head["hidden"], "head.hidden", positive=False)
    for k in ("dueling", "actor_critic"):
        if not isinstance(head.get(k, False), bool):
            raise ValueError(f"model config: head.{k} is {head[k]!r}, expected true or false")
    noisy = head.get("noisy")
    if noisy is not None:
        _fields(noisy, "head.noisy", ("sigma0",))
        if _number(noisy["sigma0"], "head.noisy.sigma0") <= 0:
            raise ValueError(f"model config: noisy sigma0 is {noisy['sigma0']}, must be positive")
    dist = head.get("distributional")
    if dist is not None:
        _fields(dist, "head.distributional", ("atoms", "v_min", "v_max"))
        if _count(dist["atoms"], "head.distributional.atoms") < 2:
            raise ValueError(f"model config: c51 needs at least 2 atoms, got {dist['atoms']}")
        lo = _number(dist["v_min"], "head.distributional.v_min")
        hi = _number(dist["v_max"], "head.distributional.v_max")
        if not lo < hi:
            raise ValueError(f"model config: c51 v_min {lo} must be below v_max {hi}")
    if head.get("actor_critic", False) and (head["dueling"] or noisy or dist):
        raise ValueError(
            "model config: an actor-critic head takes none of dueling, noisy or distributional"
        )
    return config


def feature_dim(config):
    """Width of the flattened features the torso produces."""
    obs, torso = config["obs"], config["torso"]
    if torso["kind"] == "mlp":
        hidden = torso["hidden"]
        return hidden[-1] if hidden else obs["stack"] * obs["height"] * obs["width"]
    c, h, w = obs["stack"], obs["height"], obs["width"]
    for i, layer in enumerate(torso["layers"]):
        k, s = layer["kernel"], layer["stride"]
        if h < k or w < k:
            raise ValueError(
                f"model config: conv layer {i} kernel {k} is larger than its {h}x{w} input"
            )
        h, w, c = (h - k) // s + 1, (w - k) // s + 1, layer["channels"]
    return c * h * w


# --- the networks -----------------------------------------------------------------------


class NoisyLinear(nn.Module):
    """warpzone's factorised Gaussian noisy layer (Fortunato et al. 2018), parameters
    ``weight_mu``, ``weight_sigma``, ``bias_mu``, ``bias_sigma``.

    It applies the mean weights only, in training and evaluation mode alike: that is
    warpzone's greedy path (evaluators, ``QPolicy::act``, and every actor of a network
    without noise). Exploring actors add noise drawn from their own seeded generator; that
    noise is not reproduced here. The sigmas are kept so the state dict matches the file.
    """

    def __init__(self, in_features, out_features):
        super().__init__()
        self.in_features, self.out_features = in_features, out_features
        self.weight_mu = nn.Parameter(torch.zeros(out_features, in_features))
        self.weight_sigma = nn.Parameter(torch.zeros(out_features, in_features))
        self.bias_mu = nn.Parameter(torch.zeros(out_features))
        self.bias_sigma = nn.Parameter(torch.zeros(out_features))

    def forward(self, x):
        return F.linear(x, self.weight_mu, self.bias_mu)

    def extra_repr(self):
        return f"in_features={self.in_features}, out_features={self.out_features}"


class Torso(nn.Module):
    """Conv layers (``conv{i}``) on the frames then a flatten, or linear layers (``fc{i}``)
    on the flattened observation; a ReLU after every layer, the last one included."""

    def __init__(self, config):
        super().__init__()
        obs, torso = config["obs"], config["torso"]
        self.kind = torso["kind"]
        self.input_scale = float(torso["input_scale"])
        self.names = []
        if self.kind == "conv":
            c_in = obs["stack"]
            for i, layer in enumerate(torso["layers"]):
                # warpzone's convolutions have no padding and no dilation.
                conv = nn.Conv2d(c_in, layer["channels"], layer["kernel"], stride=layer["stride"])
                self.add_module(f"conv{i}", conv)
                self.names.append(f"conv{i}")
                c_in = layer["channels"]
        else:
            width = obs["stack"] * obs["height"] * obs["width"]
            for i, h in enumerate(torso["hidden"]):
                self.add_module(f"fc{i}", nn.Linear(width, h))
                self.names.append(f"fc{i}")
                width = h

    def forward(self, x):
        # warpzone folds the scale into the first layer's weights instead (cheaper on a
        # batch of frames); scaling the input is the same function.
        if self.input_scale != 1.0:
            x = x * self.input_scale
        if self.kind == "mlp":
            # Row-major over (stack, height, width), as warpzone flattens the tiles grid.
            x = x.flatten(1)
        for name in self.names:
            x = F.relu(getattr(self, name)(x))
        # Channels outermost, then rows, then columns: PyTorch's own order, and warpzone's.
        return x.flatten(1)

    def extra_repr(self):
        return f"kind={self.kind!r}, input_scale={self.input_scale!r}"


class QHead(nn.Module):
    """The advantage stream (``adv_hidden``, ``adv_out``) and, for a dueling head, the
    value stream (``value_hidden``, ``value_out``); ``*_hidden`` only when ``hidden > 0``.
    Each stream is ReLU between its two layers; noisy heads use NoisyLinear throughout."""

    def __init__(self, features, num_actions, head):
        super().__init__()
        dense = NoisyLinear if head.get("noisy") else nn.Linear
        dist = head.get("distributional")
        self.atoms = dist["atoms"] if dist else 1
        self.hidden = head["hidden"]
        self.streams = [("adv", num_actions * self.atoms)]
        if head["dueling"]:
            self.streams.append(("value", self.atoms))
        for name, out in self.streams:
            width = features
            if self.hidden > 0:
                self.add_module(f"{name}_hidden", dense(features, self.hidden))
                width = self.hidden
            self.add_module(f"{name}_out", dense(width, out))

    def stream(self, name, f):
        if self.hidden > 0:
            f = F.relu(getattr(self, f"{name}_hidden")(f))
        return getattr(self, f"{name}_out")(f)


class _WarpzoneNet(nn.Module):
    """What both network families share: the config, the torso, input checks."""

    def __init__(self, config):
        super().__init__()
        validate_config(config)
        self.config = config
        obs = config["obs"]
        self.obs_shape = (obs["stack"], obs["height"], obs["width"])
        self.num_actions = config["num_actions"]
        # Weights version of the loaded file (0: freshly built), as warpzone numbers them.
        self.version = 0
        self.torso = Torso(config)

    def _input(self, obs):
        """A float32 (N, stack, height, width) batch on the network's device, in the raw
        observation units (0..255): float observations are not expected pre-scaled, as in
        warpzone, which applies the torso's input_scale itself."""
        obs = torch.as_tensor(obs)
        if obs.dim() != 4 or tuple(obs.shape[1:]) != self.obs_shape:
            s, h, w = self.obs_shape
            hint = ""
            if tuple(obs.shape) == self.obs_shape:
                hint = "; add a batch dimension with obs.unsqueeze(0) for a single observation"
            raise ValueError(
                f"observation batch has shape {tuple(obs.shape)}, this network takes "
                f"(N, {s}, {h}, {w}) (batch, stack, height, width){hint}"
            )
        if obs.dtype == torch.bool or obs.is_complex():
            raise ValueError(
                f"observation batch has dtype {obs.dtype}: pass uint8 frames or float values 0..255"
            )
        param = next(self.parameters())
        return obs.to(device=param.device, dtype=torch.float32)

    def _scores(self, obs):
        raise NotImplementedError

    @torch.no_grad()
    def act(self, obs):
        """The greedy action per observation, int64 (N,): the best Q-value, or the most
        likely action of an actor-critic. Ties go to the lower action index, as in warpzone."""
        # torch.argmax returns the first maximum, as warpzone's argmax_rows does.
        return self._scores(obs).argmax(dim=1)


class WarpzoneQNetwork(_WarpzoneNet):
    """A Q-network: ``forward(obs)`` gives Q-values (N, actions). For a C51 head they are
    the expectation of each action's return distribution over the support, and
    ``log_probs(obs)`` gives that distribution as log-probabilities (N, actions, atoms)."""

    def __init__(self, config):
        super().__init__(config)
        if config["head"].get("actor_critic", False):
            raise ValueError("model config has an actor-critic head: build a WarpzoneActorCritic")
        self.head = QHead(feature_dim(config), self.num_actions, config["head"])
        dist = config["head"].get("distributional")
        # Not a parameter and not in the file: rebuilt from the config, like warpzone's.
        support = (
            torch.linspace(float(dist["v_min"]), float(dist["v_max"]), dist["atoms"])
            if dist
            else None
        )
        self.register_buffer("support", support, persistent=False)

    def _combined(self, obs):
        """Per-action outputs (N, actions, atoms) before any softmax."""
        f = self.torso(self._input(obs))
        n, a, atoms = f.shape[0], self.num_actions, self.head.atoms
        adv = self.head.stream("adv", f).view(n, a, atoms)
        if self.config["head"]["dueling"]:
            value = self.head.stream("value", f).view(n, 1, atoms)
            # Q = V + A - mean(A): the mean over actions, per atom for C51.
            return value + adv - adv.mean(dim=1, keepdim=True)
        return adv

    def forward(self, obs):
        combined = self._combined(obs)
        if self.support is None:
            return combined.view(combined.shape[0], self.num_actions)
        # Softmax over each action's atoms, then the mean return under that distribution.
        probs = combined.log_softmax(dim=-1).exp()
        return (probs * self.support.view(1, 1, -1)).sum(dim=-1)

    def log_probs(self, obs):
        """C51 only: log-probabilities (N, actions, atoms) over ``self.support``."""
        if self.support is None:
            raise ValueError(
                "log_probs needs a distributional (C51) head; this network gives Q-values only"
            )
        return self._combined(obs).log_softmax(dim=-1)

    def _scores(self, obs):
        return self(obs)


class ActorCriticHead(nn.Module):
    """PPO's head: an optional ``shared`` ReLU layer, then ``policy`` logits and a scalar
    ``value``, both linear."""

    def __init__(self, features, num_actions, hidden):
        super().__init__()
        width = features
        if hidden > 0:
            self.shared = nn.Linear(features, hidden)
            width = hidden
        else:
            self.shared = None
        self.policy = nn.Linear(width, num_actions)
        self.value = nn.Linear(width, 1)


class WarpzoneActorCritic(_WarpzoneNet):
    """PPO's actor-critic: ``forward(obs)`` gives ``(logits, value)``, unnormalised
    log-probabilities (N, actions) and state values (N,). warpzone's actors sample the
    action from ``softmax(logits)``; ``act`` takes the most likely one (its evaluators')."""

    def __init__(self, config):
        super().__init__(config)
        if not config["head"].get("actor_critic", False):
            raise ValueError("model config has a Q head: build a WarpzoneQNetwork")
        self.head = ActorCriticHead(feature_dim(config), self.num_actions, config["head"]["hidden"])

    def forward(self, obs):
        f = self.torso(self._input(obs))
        if self.head.shared is not None:
            f = F.relu(self.head.shared(f))
        return self.head.policy(f), self.head.value(f).squeeze(-1)

    def _scores(self, obs):
        return self(obs)[0]


def build(config):
    """A freshly initialised network for a model config dict (PyTorch's default init, not
    warpzone's): a WarpzoneActorCritic for an actor-critic head, else a WarpzoneQNetwork."""
    validate_config(config)
    if config["head"].get("actor_critic", False):
        return WarpzoneActorCritic(config)
    return WarpzoneQNetwork(config)


# --- reading files ----------------------------------------------------------------------


def _open(path):
    if not os.path.exists(path):
        raise FileNotFoundError(f"no weights file at {path}")
    try:
        return safe_open(str(path), framework="pt")
    except Exception as e:  # safetensors raises its own error types, and OSError
        raise ValueError(
            f"{path} is not a safetensors file ({e}): pass warpzone's exported weights "
            "(weights.safetensors) or a learner checkpoint"
        ) from e


def _parse_json(text, path, key):
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: metadata {key} is not valid JSON ({e}): the file is damaged") from e


def _header(f, path):
    """(config, version, tensor-name prefix, what the file is) from a file's metadata."""
    meta = f.metadata() or {}
    if META_MODEL_CONFIG in meta:
        config = _parse_json(meta[META_MODEL_CONFIG], path, META_MODEL_CONFIG)
        try:
            version = int(meta.get(META_VERSION, "0"))
        except ValueError:
            # warpzone reads a version it cannot parse as 0 too.
            version = 0
        return config, version, "", "exported weights"
    if META_CHECKPOINT in meta:
        record = _parse_json(meta[META_CHECKPOINT], path, META_CHECKPOINT)
        config = (record.get("config") or {}).get("model") if isinstance(record, dict) else None
        if config is None:
            raise ValueError(
                f"{path}: checkpoint metadata has no config.model: the checkpoint is damaged "
                "or from another program; export weights with warpzone instead"
            )
        version = record.get("weights_version", 0)
        if not isinstance(version, int) or isinstance(version, bool):
            version = 0
        return config, version, CHECKPOINT_PREFIX, "learner checkpoint"
    raise ValueError(
        f"{path} is a safetensors file but not warpzone weights: its metadata has neither "
        f"{META_MODEL_CONFIG} (exported weights) nor {META_CHECKPOINT} (a learner checkpoint); "
        "pass a file warpzone wrote"
    )


def model_config(path):
    """The model config dict a weights file or learner checkpoint carries, validated."""
    with _open(path) as f:
        config, _, _, _ = _header(f, path)
    return validate_config(config)


_DTYPES = {"F32": "float32"}


def _state(f, path, prefix, net):
    """The file's tensors for ``net``, refusing missing, extra or mis-shaped ones as
    warpzone does: a network that loads partly would run with some random layers."""
    want = net.state_dict()
    have = {k[len(prefix):]: k for k in f.keys() if k.startswith(prefix)}
    missing = sorted(set(want) - set(have))
    extra = sorted(set(have) - set(want))
    if missing or extra:
        problems = [f"lack tensor {prefix + k!r}" for k in missing]
        problems += [f"have unexpected tensor {have[k]!r}" for k in extra]
        raise ValueError(
            f"{path}: the weights {' and '.join(problems)} for the network their metadata "
            "describes: the file was changed after warpzone wrote it, or its tensors come "
            "from a different network; re-export the weights with warpzone"
        )
    state = {}
    for k, p in want.items():
        s = f.get_slice(have[k])
        dtype, shape = s.get_dtype(), list(s.get_shape())
        if dtype != "F32" or shape != list(p.shape):
            raise ValueError(
                f"{path}: tensor {have[k]!r} has shape {shape} and dtype {dtype}, the "
                f"network needs float32 {list(p.shape)}: the file does not match its own "
                "model config; re-export it with warpzone"
            )
        state[k] = f.get_tensor(have[k])
    return state


def load(path, device="cpu"):
    """The network in a warpzone weights file or learner checkpoint, with its weights, on
    ``device``, in eval mode. Its ``config`` attribute holds the model config dict,
    ``version`` the weights version, ``source`` which kind of file it came from. Raises
    ``ValueError`` for a file that is not warpzone weights or does not match its config."""
    with _open(path) as f:
        config, version, prefix, source = _header(f, path)
        net = build(config)
        state = _state(f, path, prefix, net)
    net.load_state_dict(state, strict=True)
    net.version = version
    net.source = source
    return net.to(device).eval()


def describe(net):
    """A few lines on a loaded network: the file kind, shapes, parameter count, layers."""
    c = net.config
    head = c["head"]
    if head.get("actor_critic", False):
        kind = "actor-critic (logits and value)"
    else:
        opts = []
        if head["dueling"]:
            opts.append("dueling")
        if head.get("noisy"):
            opts.append("noisy")
        if head.get("distributional"):
            opts.append(f"c51 with {head['distributional']['atoms']} atoms")
        kind = "q-network" + (f" ({', '.join(opts)})" if opts else "")
    params = sum(p.numel() for p in net.parameters())
    lines = [
        f"{getattr(net, 'source', 'network')}, weights version {net.version}",
        f"kind: {kind}",
        f"observation: (N, {', '.join(map(str, net.obs_shape))}) (batch, stack, height, width)",
        f"actions: {net.num_actions}",
        f"parameters: {params:,}",
        f"config: {json.dumps(c)}",
        str(net),
    ]
    return "\n".join(lines)


# --- the command line -------------------------------------------------------------------


def _max_diff(name, got, want):
    if tuple(got.shape) != tuple(want.shape):
        raise ValueError(f"fixture {name} has shape {tuple(want.shape)}, the network gave {tuple(got.shape)}")
    return (got.double() - want.double()).abs().max().item() if want.numel() else 0.0


def check(fixture_path, weights_path):
    """Runs the network of ``weights_path`` on the fixture's ``obs`` and compares every
    output the fixture holds; returns True when all are within TOLERANCE."""
    from safetensors.torch import load_file

    try:
        fx = load_file(str(fixture_path))
    except Exception as e:
        raise ValueError(f"{fixture_path} is not a safetensors fixture ({e})") from e
    if "obs" not in fx:
        raise ValueError(f"{fixture_path} holds no obs tensor: not a check fixture")
    net = load(weights_path)
    obs = fx["obs"]
    diffs = {}
    with torch.no_grad():
        ac = isinstance(net, WarpzoneActorCritic)
        if ac != ("logits" in fx):
            raise ValueError(
                f"{fixture_path} expects {'logits and value' if 'logits' in fx else 'Q-values'}, "
                f"but {weights_path} holds {'an actor-critic' if ac else 'a Q-network'}"
            )
        # uint8 frames as actors send them, and the same values as floats.
        for label, x in (("uint8", obs), ("float", obs.float())):
            if ac:
                logits, value = net(x)
                diffs[f"logits ({label} obs)"] = _max_diff("logits", logits, fx["logits"])
                diffs[f"value ({label} obs)"] = _max_diff("value", value, fx["value"])
            else:
                diffs[f"q ({label} obs)"] = _max_diff("q", net(x), fx["q"])
        if "log_probs" in fx:
            diffs["log_probs"] = _max_diff("log_probs", net.log_probs(obs), fx["log_probs"])
        if "actions" in fx:
            scores = fx["logits"] if ac else fx["q"]
            got = net.act(obs)
            want = fx["actions"].to(torch.int64)
            # A different action is only acceptable where the expected scores tie within
            # the tolerance (rounding may then pick either).
            best = scores.max(dim=1).values
            at_got = scores.gather(1, got.view(-1, 1)).squeeze(1)
            bad = (got != want) & (best - at_got > TOLERANCE)
            diffs["greedy actions"] = float(bad.sum().item())
    ok = True
    for name, d in diffs.items():
        if name == "greedy actions":
            passed = d == 0
            print(f"check {name}: {int(d)} of {obs.shape[0]} differ {'(ok)' if passed else '(FAIL)'}")
        else:
            passed = d < TOLERANCE
            print(f"check {name}: max abs difference {d:.3g} "
                  f"{'<' if passed else '>='} {TOLERANCE:g} {'(ok)' if passed else '(FAIL)'}")
        ok &= passed
    return ok


def main(argv=None):
    p = argparse.ArgumentParser(
        prog="warpzone_model.py",
        description="Load warpzone weights (exported or a learner checkpoint) into PyTorch.",
    )
    p.add_argument("weights", help="exported weights or a learner checkpoint (.safetensors)")
    p.add_argument(
        "--check", metavar="FIXTURE",
        help="compare the outputs on FIXTURE's obs with those it holds (exit 1 beyond 1e-4)",
    )
    args = p.parse_args(argv)
    try:
        if args.check:
            ok = check(args.check, args.weights)
            print("ok" if ok else "FAIL: outputs differ from warpzone's")
            return 0 if ok else 1
        print(describe(load(args.weights)))
        return 0
    except (ValueError, FileNotFoundError) as e:
        print(f"warpzone_model: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
