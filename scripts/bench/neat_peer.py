#!/usr/bin/env python3
"""NEAT evaluation benchmark, the peer's half: every genome of a warpzone generation file
played on 1-1 of gym-super-mario-bros 7.4.0 (nes-py 8.2.1), its network built and run by the
neat-python package, one genome after another in one process.

Protocol (warpzone's NEAT evaluation does the same):
  env       SuperMarioBrosEnv(target=(1, 1)) without gym.make or JoypadSpace, env.reset()
            before each genome; the `neat-14` action set (env/src/actions.rs) as pad bytes
  inputs    the 13x16 tiles grid read from RAM as env/src/tiles.rs reads it, row-major,
            empty 0.0, solid 1.0, enemy -1.0, Mario 0.5; the bias input is 1.0
  network   neat.genome.DefaultGenome -> neat.nn.FeedForwardNetwork: activation "mario"
            (2 / (1 + exp(-4.9 x)) - 1), aggregation sum, node bias 0, response 1, weights
            rounded to f32; the action is the argmax of the 14 outputs, ties to the lowest
  skip      the action's pad is held for 4 env.step calls (fewer once done); `frames`
            counts env.step calls
  stop      done, or frames - last_progress >= 20 + frames / 4, checked after each agent
            step; last_progress is the frame count when x last passed its maximum
  fitness   (max_x - start_x) - frames / 2 + (1000 if the flag was reached), start_x read
            from RAM right after the reset

neat-python computes in float64, warpzone's network (neat/src/network.rs) in float32.
--check also runs a float32 reference of warpzone's network (numpy float32 scalars, exp
through the C library's expf as Rust's f32::exp; its outputs equal warpzone's bit for bit)
on every step and counts the steps whose action differs; --drive f32 plays the reference's actions instead, which give
warpzone's own fitnesses. The timings include the reference when --check or --drive f32 is
given, so measure without them.

Timing: from the first genome's network build to the last genome's end (loading the file and
creating the env are left out). evals/s = genomes / seconds, frames/s = env.step calls /
seconds.

Set-up (the peer venv of scripts/peer/record_trace.py, plus neat-python):
    python3 -m venv .peer-venv
    .peer-venv/bin/pip install "numpy<2" nes-py==8.2.1 gym-super-mario-bros==7.4.0 \
        gym==0.26.2 neat-python
A generation file (Pool::to_json of warpzone-neat; 208 inputs, 14 outputs):
    cargo run --release -p warpzone-neat --example generation -- /tmp/gen.json \
        --population 300 --generations 5 --seed 1
Side by side with warpzone (its `bench neat` on the same genomes before and after the peer,
every genome's score compared):
    .peer-venv/bin/python scripts/bench/neat_peer.py --generation /tmp/gen.json \
        --warpzone target/release/warpzone
Usage:
    .peer-venv/bin/python scripts/bench/neat_peer.py --generation /tmp/gen.json \
        [--limit N] [--json] [--out fitness.jsonl] [--check] [--drive neat-python|f32]
"""
import argparse
import ctypes
import ctypes.util
import heapq
import json
import math
import statistics
import sys
import time
import types

import numpy as np

import neat
from neat.genes import DefaultConnectionGene, DefaultNodeGene
from gym_super_mario_bros import SuperMarioBrosEnv

# --- the action set -------------------------------------------------------------------

BUTTONS = {"right": 0x80, "left": 0x40, "down": 0x20, "up": 0x10, "start": 0x08,
           "select": 0x04, "B": 0x02, "A": 0x01, "NOOP": 0x00}
NEAT_14 = [["NOOP"], ["right"], ["right", "A"], ["right", "B"], ["right", "A", "B"], ["A"],
           ["left"], ["left", "A"], ["left", "B"], ["left", "A", "B"], ["down"], ["up"], ["B"],
           ["A", "B"]]
PADS = [sum(BUTTONS[b] for b in combo) for combo in NEAT_14]

FRAME_SKIP = 4
NUM_INPUTS = 208  # 13 rows x 16 columns, the bias not counted
NUM_OUTPUTS = len(PADS)

# --- the tiles observation (env/src/tiles.rs) -------------------------------------------

ROWS, COLS = 13, 16
# Cell values as network inputs: SOLID(85) -> 1.0, ENEMY(170) -> -1.0, MARIO(255) -> 0.5,
# EMPTY(0) -> 0.0.
SOLID_IN, ENEMY_IN, MARIO_IN = 1.0, -1.0, 0.5
SCREEN_COLS = np.arange(COLS)


def cell(left, x, y):
    """Grid (row, col) of a level position, or None off screen; row 0 is screen y 32..48."""
    col = (x - left + 8) // 16  # Python's // floors, as div_euclid for a positive divisor
    row = (y + 8 - 32) // 16
    if 0 <= col < COLS and 0 <= row < ROWS:
        return row, col
    return None


def tiles_inputs(ram):
    """The 208 network inputs for the current RAM, row-major, as a float64 array."""
    left = int(ram[0x071A]) * 256 + int(ram[0x071C])
    # The metatile column under the centre of each screen column, in the block buffer's two
    # pages of 13 rows x 16 columns at $0500 and $05D0.
    level_col = np.maximum(left + 16 * SCREEN_COLS + 8, 0) // 16
    page = (level_col // 16) % 2
    col = level_col % 16
    blocks = ram[0x0500:0x0500 + 2 * ROWS * COLS].reshape(2, ROWS, COLS)
    grid = np.where(blocks[page, :, col].T != 0, SOLID_IN, 0.0)
    for i in range(5):
        if ram[0x000F + i] == 0:
            continue
        x = int(ram[0x006E + i]) * 256 + int(ram[0x0087 + i])
        at = cell(left, x, int(ram[0x00CF + i]))
        if at is not None:
            grid[at] = ENEMY_IN
    at = cell(left, int(ram[0x6D]) * 256 + int(ram[0x86]), int(ram[0x00CE]))
    if at is not None:
        grid[at] = MARIO_IN
    return grid.reshape(-1)


# --- the network through neat-python ----------------------------------------------------


def mario(x):
    """MarI/O's sigmoid in float64. Below -140, exp(-4.9 x) would overflow math.exp; the
    result there is -1.0 exactly anyway."""
    if x < -140.0:
        return -1.0
    return 2.0 / (1.0 + math.exp(-4.9 * x)) - 1.0


def neat_python_config():
    """neat-python's genome config for 209 inputs (the bias last) and 14 outputs, with the
    "mario" activation. Only its keys and function tables are used: nothing is mutated."""
    params = {
        "num_inputs": str(NUM_INPUTS + 1), "num_outputs": str(NUM_OUTPUTS), "num_hidden": "0",
        "feed_forward": "true", "initial_connection": "unconnected",
        "compatibility_disjoint_coefficient": "1.0", "compatibility_weight_coefficient": "0.4",
        "conn_add_prob": "0.0", "conn_delete_prob": "0.0",
        "node_add_prob": "0.0", "node_delete_prob": "0.0",
        "activation_default": "mario", "activation_mutate_rate": "0.0",
        "activation_options": "mario",
        "aggregation_default": "sum", "aggregation_mutate_rate": "0.0",
        "aggregation_options": "sum",
        "enabled_default": "true", "enabled_mutate_rate": "0.0",
    }
    # Bias 0 and response 1 on every node; the genes below set each value themselves.
    for name, value in (("bias", 0.0), ("response", 1.0), ("weight", 0.0)):
        for item, v in (("init_mean", value), ("init_stdev", 0.0), ("replace_rate", 0.0),
                        ("mutate_rate", 0.0), ("mutate_power", 0.0), ("max_value", 30.0),
                        ("min_value", -30.0)):
            params[f"{name}_{item}"] = str(v)
    genome_config = neat.DefaultGenome.parse_config(params)
    genome_config.add_activation("mario", mario)
    return types.SimpleNamespace(genome_config=genome_config)


def neat_python_key(node_id):
    """warpzone node id -> neat-python node key: inputs and the bias (id 208) are the input
    pins -1..-209, outputs (ids 209..222) are 0..13, hidden ids stay (all above 222)."""
    if node_id <= NUM_INPUTS:
        return -node_id - 1
    if node_id <= NUM_INPUTS + NUM_OUTPUTS:
        return node_id - NUM_INPUTS - 1
    return node_id


def f32(w):
    """A weight rounded to float32, as warpzone's network stores it."""
    return float(np.float32(w))


def neat_python_genome(member):
    """A neat.genome.DefaultGenome holding the same nodes and links (in the file's innovation
    order, which FeedForwardNetwork keeps per node)."""
    g = neat.DefaultGenome(member["id"])
    for node in member["genome"]["nodes"]:
        if node["kind"] in ("output", "hidden"):
            key = neat_python_key(node["id"])
            ng = DefaultNodeGene(key)
            ng.bias, ng.response, ng.time_constant = 0.0, 1.0, 1.0
            ng.activation, ng.aggregation = "mario", "sum"
            g.nodes[key] = ng
    for c in member["genome"]["connections"]:
        key = (neat_python_key(c["in_node"]), neat_python_key(c["out_node"]))
        cg = DefaultConnectionGene(key, innovation=int(c["innovation"]))
        cg.weight, cg.enabled = f32(c["weight"]), bool(c["enabled"])
        g.connections[key] = cg
    return g


def argmax(values):
    """Index of the largest value, ties to the lowest index."""
    best = 0
    for i in range(1, len(values)):
        if values[i] > values[best]:
            best = i
    return best


class NeatPythonPolicy:
    def __init__(self, member, config):
        self.net = neat.nn.FeedForwardNetwork.create(neat_python_genome(member), config)

    def act(self, inputs):
        return argmax(self.net.activate(inputs.tolist() + [1.0]))


# --- the float32 reference (neat/src/network.rs) ------------------------------------------

F32_ONE, F32_TWO, F32_K = np.float32(1.0), np.float32(2.0), np.float32(-4.9)
F32_INF = np.float32(np.inf)


def _libm_expf():
    """The C library's expf, which Rust's f32::exp calls; None where it cannot be loaded."""
    try:
        libm = ctypes.CDLL(ctypes.util.find_library("m") or "libm.so.6")
        f = libm.expf
    except (OSError, AttributeError):
        return None
    f.restype, f.argtypes = ctypes.c_float, [ctypes.c_float]
    return f


_EXPF = _libm_expf()


def expf(x):
    """exp of a float32 as Rust's f32::exp computes it: the C library's expf (glibc's is
    within 0.502 ulp, not always the nearest float). numpy's float32 exp is another
    function: it differs from glibc in the last bit for about 40% of arguments. Without a
    loadable libm, exp in float64 rounded to float32 (differs from glibc ~0.06% of the time)."""
    if _EXPF is not None:
        return np.float32(_EXPF(float(x)))
    x = float(x)
    if x > 100.0:  # past float32's range (88.7); math.exp itself would overflow above 709
        return F32_INF
    return np.float32(math.exp(x))


class F32Reference:
    """warpzone's Network: Kahn's order over the enabled links taking the lowest ready node
    index first; only nodes with an enabled incoming link are computed, each as
    sigmoid(sum of value * weight over its links in gene order), all in float32."""

    def __init__(self, member):
        nodes = member["genome"]["nodes"]
        index = {node["id"]: i for i, node in enumerate(nodes)}
        n = len(nodes)
        incoming = [[] for _ in range(n)]
        outgoing = [[] for _ in range(n)]
        for c in member["genome"]["connections"]:
            if c["enabled"]:
                a, b = index[c["in_node"]], index[c["out_node"]]
                incoming[b].append((a, np.float32(c["weight"])))
                outgoing[a].append(b)
        indegree = [len(links) for links in incoming]
        ready = [v for v in range(n) if indegree[v] == 0]
        heapq.heapify(ready)
        order, placed = [], [False] * n
        while ready:
            v = heapq.heappop(ready)
            order.append(v)
            placed[v] = True
            for w in outgoing[v]:
                indegree[w] -= 1
                if indegree[w] == 0:
                    heapq.heappush(ready, w)
        order += [v for v in range(n) if not placed[v]]
        self.steps = [(v, incoming[v]) for v in order
                      if incoming[v] and nodes[v]["kind"] not in ("input", "bias")]
        self.outputs = [v for v in range(n) if nodes[v]["kind"] == "output"]
        self.values = [np.float32(0.0)] * n

    def act(self, inputs):
        values = self.values
        values[:NUM_INPUTS] = list(inputs.astype(np.float32))  # float32 scalars
        values[NUM_INPUTS] = F32_ONE
        for node, links in self.steps:
            s = np.float32(0.0)
            for src, w in links:
                s = s + values[src] * w
            values[node] = F32_TWO / (F32_ONE + expf(F32_K * s)) - F32_ONE
        return argmax([values[v] for v in self.outputs])


# --- evaluation ---------------------------------------------------------------------------


def evaluate(env, policy, check=None):
    """Plays one genome; returns (max_x, start_x, frames, flag, steps, mismatches)."""
    env.reset()
    ram = env.ram
    start_x = int(ram[0x6D]) * 256 + int(ram[0x86])
    max_x, last_progress, frames = start_x, 0, 0
    steps = mismatches = 0
    info = {"flag_get": False}
    while True:
        inputs = tiles_inputs(env.ram)
        action = policy.act(inputs)
        if check is not None and check.act(inputs) != action:
            mismatches += 1
        steps += 1
        pad = PADS[action]
        done = False
        for _ in range(FRAME_SKIP):
            _, _, done, info = env.step(pad)
            frames += 1
            if done:
                break
        x = int(info["x_pos"])
        if x > max_x:
            max_x, last_progress = x, frames
        if done or frames - last_progress >= 20 + frames / 4:
            break
    return max_x, start_x, frames, bool(info["flag_get"]), steps, mismatches


def main():
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--generation", required=True, help="Pool::to_json() of warpzone-neat")
    p.add_argument("--limit", type=int, default=None, help="evaluate only the first N genomes")
    p.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    p.add_argument("--out", default=None, help="write one JSON line per genome here")
    p.add_argument("--check", action="store_true",
                   help="count steps where the float32 reference picks another action")
    p.add_argument("--drive", choices=["neat-python", "f32"], default="neat-python",
                   help="whose actions play the game (f32: warpzone's own fitnesses)")
    p.add_argument("--warpzone", default=None, metavar="BIN",
                   help="also run `BIN bench neat` on the same genomes right before and after "
                        "the peer (one env, one thread), compare every genome's fitness and "
                        "print the speed ratio")
    a = p.parse_args()
    ours = []
    if a.warpzone:
        ours.append(run_warpzone(a.warpzone, a.generation, a.limit))

    with open(a.generation) as f:
        pool = json.load(f)
    if (pool["num_inputs"], pool["num_outputs"]) != (NUM_INPUTS, NUM_OUTPUTS):
        sys.exit(f"{a.generation}: {pool['num_inputs']} inputs and {pool['num_outputs']} "
                 f"outputs; this benchmark needs {NUM_INPUTS} and {NUM_OUTPUTS}")
    members = pool["genomes"][:a.limit] if a.limit is not None else pool["genomes"]
    config = neat_python_config()
    env = SuperMarioBrosEnv(target=(1, 1))
    out = open(a.out, "w") if a.out else None

    records = []
    total_frames = total_steps = total_mismatches = genomes_mismatching = 0
    t0 = last_print = time.perf_counter()
    for k, member in enumerate(members):
        if a.drive == "f32":
            policy = F32Reference(member)
            check = NeatPythonPolicy(member, config) if a.check else None
        else:
            policy = NeatPythonPolicy(member, config)
            check = F32Reference(member) if a.check else None
        max_x, start_x, frames, flag, steps, mismatches = evaluate(env, policy, check)
        fitness = (max_x - start_x) - frames / 2 + (1000 if flag else 0)
        rec = {"id": member["id"], "fitness": fitness, "max_x": max_x, "frames": frames,
               "flag": flag}
        if a.check:
            rec["steps"], rec["mismatches"] = steps, mismatches
        records.append(rec)
        if out:
            out.write(json.dumps(rec) + "\n")
        total_frames += frames
        total_steps += steps
        total_mismatches += mismatches
        genomes_mismatching += mismatches > 0
        now = time.perf_counter()
        if now - last_print >= 5.0 or k + 1 == len(members):
            last_print = now
            print(f"{k + 1}/{len(members)} genomes, {(k + 1) / (now - t0):.2f} evals/s, "
                  f"{total_frames / (now - t0):.0f} frames/s", file=sys.stderr, flush=True)
    seconds = time.perf_counter() - t0
    if out:
        out.close()

    n = len(records)
    fit = [r["fitness"] for r in records]
    report = {
        "evals_per_s": round(n / seconds, 3) if seconds > 0 else None,
        "frames_per_s": round(total_frames / seconds, 1) if seconds > 0 else None,
        "genomes": n,
        "seconds": round(seconds, 3),
    }
    whose = "float32 reference" if a.drive == "f32" else "neat-python (float64)"
    print(f"peer, {whose} actions: {n} genomes, {total_frames} env frames in {seconds:.2f} s")
    print(f"  {report['evals_per_s']} genome evaluations/s, {report['frames_per_s']} env frames/s")
    if fit:
        print(f"  fitness min {min(fit):g} median {statistics.median(fit):g} max {max(fit):g}, "
              f"{sum(f > 0 for f in fit)} above 0, {sum(r['flag'] for r in records)} flags")
    if a.check:
        print(f"  float32 reference: {total_mismatches} of {total_steps} steps chose another "
              f"action, in {genomes_mismatching} of {n} genomes")
    if a.warpzone:
        ours.append(run_warpzone(a.warpzone, a.generation, a.limit))
        report["warpzone_evals_per_s"] = [round(o["evals_per_s"], 2) for o in ours]
        wz = statistics.mean(o["evals_per_s"] for o in ours)
        report["ratio"] = round(wz / report["evals_per_s"], 2)
        theirs = {r["id"]: (r["fitness"], r["max_x"], r["frames"], r["flag"]) for r in records}
        differ = [g for g, v in ours[-1]["genomes_seen"].items() if theirs.get(g) != v]
        report["fitness_mismatches"] = len(differ)
        print(f"  warpzone (before, after): {report['warpzone_evals_per_s']} genome "
              f"evaluations/s: {report['ratio']}x the peer; {len(differ)} of {n} genomes "
              f"scored differently")
    if a.json:
        print(json.dumps(report))
    return 0


def run_warpzone(binary, generation, limit):
    """`warpzone bench neat` on the same file: its JSON summary plus every genome's
    (fitness, max_x, frames, flag) by id."""
    import os
    import subprocess
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "fitness.jsonl")
        cmd = [binary, "bench", "neat", "--generation", generation, "--envs", "1", "--json",
               "--out", out]
        if limit is not None:
            cmd += ["--limit", str(limit)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"{' '.join(cmd)} failed:\n{r.stderr}")
        summary = json.loads(r.stdout.strip().splitlines()[-1])
        with open(out) as f:
            rows = [json.loads(line) for line in f]
    summary["genomes_seen"] = {row["genome_id"]: (row["fitness"], row["max_x"], row["frames"],
                                                  row["flag"]) for row in rows}
    return summary


if __name__ == "__main__":
    sys.exit(main())
