#!/usr/bin/env python3
"""Regenerate docs/measurements.md: every figure hexrobust produces, measured on one commit.

    python3 docs/measurements.py                    # cargo build --release, then measure
    python3 docs/measurements.py --binary PATH      # measure that binary instead
    python3 docs/measurements.py --list             # the sections and their commands only

The README and docs/guide.md quote no figure a run produces (an error, a probability, a
margin, a time, a throughput); they link the section of docs/measurements.md that
measures it. This script writes that page, always all of its sections, so that the page
is one consistent measurement of one build.

Each section runs its commands in a fresh temporary directory that holds a copy of the
repository's `studies/` (so the command lines read `studies/...` as in the docs) and
receives every `--out`; nothing in the repository is written but docs/measurements.md,
which is written whole (a temporary file renamed over it) once every section has run.
For each command the page records the exact command line, its exit status, its wall
time and peak resident memory, its standard output verbatim and its standard error
(notices), marked as such; some sections add figures read from the report's
`summary.json` (marked with the file they come from). The header gives the commit (and
whether the tree had uncommitted changes), the date, the machine (CPU model, cores,
memory, the GPU adapters `hexrobust devices` lists) and the binary's version.

A command that exits with a status other than the one its section expects stops the
script with an error naming the section and the command; so does a binary that lacks
one of the commands the sections use (checked with `hexrobust <command> --help` before
anything runs). Either way the existing docs/measurements.md is left as it was; with
`--keep-going` the command is marked on the page as unexpected, the other sections
still run, the page is written, and the script exits with status 1.

Sections (their names are the page's anchors, linked from the docs: keep them stable),
with the wall time each took or is estimated to take on a 2-core machine (AMD EPYC
Zen 3 VM, the CPU backend; lavapipe as the only adapter):

    paper              run studies/paper.toml --backend cpu                          ~5 s
    paper-gpu          the same with --backend gpu, only when `devices` lists one   ~40 s
    calibration        run and calibrate studies/paper_backdrivable.toml, base      ~4-20 min
    margins            margins studies/paper.toml, studies/super_twisting.toml       ~1 s
    validate-own-path  validate and run studies/own_path.toml                        ~5 s
    robustness         run studies/robustness.toml --instances 1500 (and 64)        ~40 s
    sensitivity        sensitivity studies/robustness.toml --base-samples 64        ~15 s
    worst              a 1000-instance run, then worst --against it                 ~30 s
    rare               rare studies/rare_failure.toml; rare robustness, SMC         ~40 s
    gate               run studies/gate.toml and gate_pass.toml --duration-s 1.5    ~5 s
    bound              bound studies/switching_gain.toml and studies/robustness.toml ~15 s
    switching-gain     the gain study and its boxes, full path, 200 per point     ~300 s
    chattering         run studies/chattering.toml --instances 40                  ~20 s
    gain-margin        run studies/gain_margin.toml                                 ~95 s
    shards             2 shards merged beside the unsharded run (200 instances)     ~20 s
    scale              10^5, 10^6, 10^7 instances over 6 steps (GPU: 10^5)          ~60 s
    bench              bench (its defaults)                                         ~55 s
    calibration-structures  calibrate every structure; only with --slow            ~60 min

In all about 15 to 35 minutes on an idle 2-core machine (the calibration's 450
evaluations of a path of about 80 s take most of it), an hour more with `--slow`
(`calibration-structures`: twelve fits of 450 evaluations), more when other work shares
the cores (a trial of the cheap sections at a load average of 10 took twice their idle
time; lavapipe's `paper-gpu` 89 s). The estimates come from trial runs of the cheap
commands and the timings the docs gave before this page existed; `calibration`'s from
its evaluations' count and a single evaluation's time. Add `cargo build --release` unless --binary
is given.

Until the script has run on a commit, docs/measurements.md holds `placeholder_page()`:
each section's heading and commands, no figures, so that the docs' links resolve.

Standard library only.
"""

import argparse
import datetime
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "measurements.md"
TIMEOUT_S = 3 * 60 * 60  # a command that runs longer than this is taken to have hung (the calibration takes about an hour)


class Cmd:
    """One command of a section: hexrobust's arguments, the exit status it should give,
    and whether it needs a GPU adapter (skipped, and said so, without one)."""

    def __init__(self, *args, status=0, gpu=False, note=None):
        self.args = list(args)
        # the exit status expected, or a tuple of those accepted (a switching-gain box's
        # gate passes, 0, or fails, 3, as its bound holds or is inadmissible)
        self.status = status if isinstance(status, tuple) else (status,)
        self.gpu = gpu
        self.note = note

    def line(self):
        return "hexrobust " + " ".join(shlex.quote(a) for a in self.args)


class Section:
    def __init__(self, name, title, what, cmds, extract=None, gpu=False, slow=False):
        self.slow = slow  # runs only with --slow (the page says so otherwise)
        self.name = name
        self.title = title
        self.what = what
        self.cmds = cmds
        self.extract = extract  # (section's temporary directory) -> list of text lines
        self.gpu = gpu  # the whole section needs an adapter


# ----------------------------------------------------------------------------------
# Figures read from a report's summary.json (the terminal shows only some of them)
# ----------------------------------------------------------------------------------


def num(x):
    if x is None:
        return "—"
    if isinstance(x, bool):
        return str(x).lower()
    if isinstance(x, int):
        return str(x)
    if x != x:
        return "NaN"
    return f"{x:.4g}"


def interval(ci):
    if not ci:
        return "[—]"
    return "[" + ", ".join(num(v) for v in ci) + "]"


def load(path):
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def guarded(fn):
    """An extractor that reports a summary it cannot read instead of stopping the page:
    the command's own output above is the measurement; these lines are a reading of it."""

    def run(tmp):
        try:
            return fn(tmp)
        except (OSError, KeyError, IndexError, TypeError, ValueError) as e:
            return [f"(could not read the figures from summary.json: {type(e).__name__}: {e})"]

    run.__name__ = fn.__name__
    return run


HEADLINE = ["mean_abs_error_sum_mm", "peak_leg_error_mm", "mean_power_w", "focus_yield_fraction"]


def mc_figures(summary, label=""):
    """Key figures of a Monte Carlo summary.json: per controller the headline metrics,
    each spec's failure probability, divergence, the largest rank correlations; the
    paired comparisons; the classical margins, nominal and over the platforms."""
    s = summary
    out = []
    run = s.get("run") or {}
    out.append(
        f"{label}instances {num(s.get('instances'))}, sampler {s.get('sampler')}, seed "
        f"{num(s.get('seed'))}; batch time {num(run.get('seconds'))} s on {run.get('engine')}"
    )
    for c in s["controllers"]:
        name = c["name"]
        out.append(f"{name} ({c.get('law')}):")
        for m in HEADLINE:
            d = c["metrics"].get(m)
            if not d:
                continue
            q = {round(x["p"], 2): x["value"] for x in d.get("quantiles", [])}
            out.append(
                f"  {m}: mean {num(d['mean'])} {interval(d.get('mean_ci95'))}, sd {num(d.get('sd'))}, "
                f"min {num(d.get('min'))}, p5 {num(q.get(0.05))}, p50 {num(q.get(0.5))}, "
                f"p95 {num(q.get(0.95))}, max {num(d.get('max'))}"
            )
        for f in c.get("failures", []):
            out.append(
                f"  P({f['spec']}): {f['failures']}/{f['instances']} = {num(f['probability'])} "
                f"{interval(f.get('ci95'))}"
            )
        dv = c.get("diverged") or {}
        out.append(f"  diverged: {num(dv.get('count'))} of {num(dv.get('instances'))}")
        rc = (c.get("rank_correlation") or {}).get("mean_abs_error_sum_mm") or {}
        best = {}
        for col, rho in rc.items():
            if rho is None:
                continue
            p = col.split("[")[0]
            if p not in best or abs(rho) > abs(best[p]):
                best[p] = rho
        top = sorted(best.items(), key=lambda kv: -abs(kv[1]))[:4]
        if top:
            out.append(
                "  Spearman ρ with mean_abs_error_sum_mm (largest |ρ| of each parameter's columns): "
                + ", ".join(f"{p} {rho:+.2f}" for p, rho in top)
            )
        w = c.get("worst_instance") or {}
        if w:
            out.append(f"  worst instance: {num(w.get('instance'))} ({num(w.get('mean_abs_error_sum_mm'))} mm)")
    for cmp in s.get("comparisons", []):
        w = cmp["b_win_rate"]
        out.append(
            f"{cmp['b']} has the smaller {w.get('metric')} than {cmp['a']} on {w['wins']}/{w['instances']} "
            f"platforms = {num(w['rate'])} {interval(w.get('ci95'))}"
        )
    cm = s.get("classical_margins") or {}
    for n in cm.get("nominal", []):
        m = n.get("margins") or {}
        out.append(
            f"classical margins, nominal, {n['controller']}: stable {num(n.get('stable'))}, gain "
            f"{num(m.get('gain_margin_db'))} dB, phase {num(m.get('phase_margin_deg'))}°, delay "
            f"{num(m.get('delay_margin_s'))} s, disk α {num(m.get('disk_margin'))}"
        )
    for p in cm.get("platforms", []):
        parts = []
        for key, unit in (("gain_margin_db", " dB"), ("phase_margin_deg", "°"), ("disk_margin", "")):
            d = p.get(key) or {}
            parts.append(
                f"{key} min/p5/p50/p95 "
                + " / ".join(num(d.get(k)) for k in ("min", "p5", "p50", "p95"))
                + unit
            )
        out.append(
            f"classical margins over {num(p.get('platforms'))} platforms, {p['controller']} (weakest leg): "
            + "; ".join(parts)
            + f"; unstable {num(p.get('unstable'))}"
        )
    return out


@guarded
def paper_figures(tmp):
    c = load(tmp / "out" / "summary.json")["calibration"]
    out = ["The readings of the gains' units (each rerun of the study):"]
    for r in c["readings"]:
        mark = " (the study's)" if r.get("the_studys") else ""
        out.append(f"  {r['reading']}{mark}: {r['met']} of {r['of']} targets met")
    sens = c["sensitivities"]
    out.append("Each figure under ±5 % moves of each calibrated and plant parameter (nominal; range):")
    for i, fig in enumerate(sens["figures"]):
        vals = [row[k][i] for row in sens["rows"] for k in ("minus", "plus") if row.get(k)]
        out.append(f"  {fig}: {num(sens['nominal'][i])}; {num(min(vals))} to {num(max(vals))}")
    return out


@guarded
def robustness_figures(tmp):
    return mc_figures(load(tmp / "out" / "summary.json"))


def without_timing(summary):
    s = dict(summary)
    s.pop("run", None)
    s.pop("created_utc", None)
    return s


@guarded
def shards_figures(tmp):
    whole = load(tmp / "whole" / "summary.json")
    merged = load(tmp / "merged" / "summary.json")
    out = ["The unsharded run (whole/summary.json):"]
    out += ["  " + x for x in mc_figures(whole)]
    out.append("The merge of its two shards (merged/summary.json):")
    out += ["  " + x for x in mc_figures(merged)]
    same_csv = (tmp / "whole" / "instances.csv").read_bytes() == (tmp / "merged" / "instances.csv").read_bytes()
    same_json = without_timing(whole) == without_timing(merged)
    out.append(f"instances.csv byte for byte the same: {'yes' if same_csv else 'NO'}")
    out.append(f"summary.json the same but for its timing record and created_utc: {'yes' if same_json else 'NO'}")
    return out


@guarded
def switching_figures(tmp):
    """One row per box: its status, the bounds, the counted runs above the sampled bound
    and their violations, and per switching function the tightness (threshold / bound)
    with its grid interval and against the settled bound."""
    out = [
        "box: status; η_min continuous / sampled / settled; saturation; counted runs above the sampled "
        "bound and below saturation, violations; per switching function: tightness [interval], "
        "against the settled bound"
    ]
    for name, d in [("switching_gain", "out")] + [(b, f"out-{b}") for b in BOXES]:
        s = load(tmp / d / "summary.json")
        t = (s.get("verdict") or {}).get("above_eta_min_sampled_unsaturated_path") or {}
        tight = []
        for x in s.get("tightness", []):
            tight.append(
                f"{x['switching']} {num(x.get('tightness'))} {interval(x.get('tightness_interval'))}, "
                f"{num(x.get('tightness_against_settled'))}"
            )
        settled = (s.get("bound") or {}).get("settled", {}).get("eta_min")
        out.append(
            f"{name}: {s.get('status')}; {num(s.get('eta_min'))} / {num(s.get('eta_min_sampled'))} / "
            f"{num(settled)}; {num(s.get('eta_saturation'))}; {num(t.get('instances'))} runs, "
            f"{num(t.get('violations'))} violations; " + ("; ".join(tight) or "no tightness (no counted point)")
        )
    return out


# ----------------------------------------------------------------------------------
# The sections
# ----------------------------------------------------------------------------------

BOXES = [
    "more_noise", "narrow_layer", "fast_disturbance", "light_actuator", "high_friction", "coulomb_model",
    "offset_payload", "heavy_payload", "self_locking_edge", "slow_filter", "strong_disturbance", "offset_start",
]
CPU = ["--backend", "cpu"]

SECTIONS = [
    Section(
        "paper",
        "The paper's study, CPU (f64)",
        "The paper-versus-simulation table, the paper's ten targets met or not, and the verdict; "
        "from the report's summary.json, each reading of the gains' units and the ±5 % sensitivities.",
        [Cmd("run", "studies/paper.toml", *CPU, "--out", "out")],
        extract=paper_figures,
    ),
    Section(
        "paper-gpu",
        "The paper's study on the GPU adapter (f32 shader)",
        "The same study on the first adapter `hexrobust devices` lists, to compare with `paper`.",
        [Cmd("run", "studies/paper.toml", "--backend", "gpu", "--out", "out", gpu=True)],
        gpu=True,
    ),
    Section(
        "calibration",
        "The constrained fit to the paper's targets",
        "The best point found with the screw's derived efficiencies left free "
        "(`studies/paper_backdrivable.toml`: 7 of 10 with a screw that back-drives, its efficiencies "
        "outside their documented ranges), then `calibrate`'s base structure from it with the derived "
        "efficiencies held to their ranges: the targets met, the objective, the best point and the "
        "targets that stay missed (docs/model.md, \"What a physically consistent model reaches\"). "
        "The structures with a candidate element (`calibrate` without `--structures`, about an hour) "
        "are in section `calibration-structures`.",
        [
            Cmd("run", "studies/paper_backdrivable.toml", "--backend", "cpu", "--out", "out-run"),
            Cmd(
                "calibrate", "studies/paper_backdrivable.toml", "--structures", "base",
                "--evaluations", "150", "--restarts", "3", "--out", "out",
            ),
        ],
    ),
    Section(
        "margins",
        "Classical margins of the nominal loops",
        "Each controller's linearised leg loop on the nominal actuator; the super-twisting study's "
        "equivalent control beside the paper's controllers.",
        [Cmd("margins", "studies/paper.toml"), Cmd("margins", "studies/super_twisting.toml")],
    ),
    Section(
        "validate-own-path",
        "Your own hexapod: studies/own_path.toml",
        "The README's worked example: the study validated, then run on the CPU.",
        [Cmd("validate", "studies/own_path.toml"), Cmd("run", "studies/own_path.toml", *CPU, "--out", "out")],
    ),
    Section(
        "robustness",
        "The robustness study, 1500 paired platforms",
        "`studies/robustness.toml` at 1500 instances (half its own 3000, the size the docs have "
        "always quoted), then at 64 instances, whose wall time is mostly the fixed cost of the "
        "report's replayed instances. The key figures of the 1500-instance report follow from its "
        "summary.json, with the classical margins over its platforms.",
        [
            Cmd("run", "studies/robustness.toml", "--instances", "1500", *CPU, "--out", "out"),
            Cmd("run", "studies/robustness.toml", "--instances", "64", *CPU, "--out", "out64"),
        ],
        extract=robustness_figures,
    ),
    Section(
        "sensitivity",
        "Sobol' indices of the robustness study",
        "N = 64 base samples (1408 runs), the CPU backend.",
        [Cmd("sensitivity", "studies/robustness.toml", "--base-samples", "64", *CPU, "--out", "out")],
    ),
    Section(
        "worst",
        "The worst platform in the robustness study's box",
        "Against a 1000-instance run, on the study's first spec (out of focus).",
        [
            Cmd("run", "studies/robustness.toml", "--instances", "1000", *CPU, "--out", "sample"),
            Cmd("worst", "studies/robustness.toml", "--against", "sample", *CPU, "--out", "out"),
        ],
    ),
    Section(
        "rare",
        "Failures too rare to sample",
        "Subset simulation against plain sampling on `studies/rare_failure.toml` (the first 2 s); "
        "then the SMC on the robustness study's out-of-focus spec over the whole path.",
        [
            Cmd("rare", "studies/rare_failure.toml", "--duration-s", "2", "--plain", "20000", *CPU, "--out", "out"),
            Cmd("rare", "studies/robustness.toml", "--controller", "smc", *CPU, "--out", "out-smc"),
        ],
    ),
    Section(
        "gate",
        "The verdict and the CI gate",
        "`studies/gate.toml` has a gated spec that fails (exit status 3, the report written); "
        "`studies/gate_pass.toml` keeps the one that passes.",
        [
            Cmd("run", "studies/gate.toml", "--duration-s", "1.5", *CPU, "--out", "out", status=3),
            Cmd("run", "studies/gate_pass.toml", "--duration-s", "1.5", *CPU, "--out", "out-pass"),
        ],
    ),
    Section(
        "bound",
        "The a-priori switching-gain bound",
        "On the switching-gain study's platform, and on the paper's own actuator (the robustness box).",
        [Cmd("bound", "studies/switching_gain.toml"), Cmd("bound", "studies/robustness.toml")],
    ),
    Section(
        "switching-gain",
        "The switching-gain study and its boxes",
        "Each over the whole path at 200 platforms per point (the same at every point), the CPU "
        "backend: η_min, the saturation limit, and the runs above and below the bound with their "
        "violations.",
        [Cmd("run", "studies/switching_gain.toml", "--instances", "200", *CPU, "--out", "out", status=(0, 3))]
        + [
            Cmd(
                "run", f"studies/switching_gain_boxes/{b}.toml", "--instances", "200", *CPU,
                "--out", f"out-{b}", status=(0, 3),
            )
            for b in BOXES
        ],
        extract=switching_figures,
    ),
    Section(
        "chattering",
        "Chattering against gain",
        "`studies/chattering.toml` at 40 instances per point.",
        [Cmd("run", "studies/chattering.toml", "--instances", "40", *CPU, "--out", "out")],
    ),
    Section(
        "gain-margin",
        "Gain tolerance ranges",
        "`studies/gain_margin.toml` as it is (100 instances per point, 147 points).",
        [Cmd("run", "studies/gain_margin.toml", *CPU, "--out", "out")],
    ),
    Section(
        "shards",
        "Shards merged against the unsharded run",
        "The robustness study at 200 instances, whole and as two shards merged; the key figures of "
        "both reports and whether they are the same.",
        [
            Cmd("run", "studies/robustness.toml", "--instances", "200", *CPU, "--out", "whole"),
            Cmd("run", "studies/robustness.toml", "--instances", "200", *CPU, "--shard", "0/2", "--out", "shard0"),
            Cmd("run", "studies/robustness.toml", "--instances", "200", *CPU, "--shard", "1/2", "--out", "shard1"),
            Cmd("merge", "shard0", "shard1", "--out", "merged"),
        ],
        extract=shards_figures,
    ),
    Section(
        "scale",
        "Many instances in constant memory",
        "The paper's study over its first 6 control steps (`--duration-s 0.005`), both controllers, "
        "at 10^5, 10^6 and 10^7 instances on the CPU, and 10^5 on the GPU adapter where there is one; "
        "the peak resident memory is each command's own.",
        [
            Cmd("run", "studies/paper.toml", "--instances", "100000", "--duration-s", "0.005", *CPU, "--out", "out-1e5"),
            Cmd("run", "studies/paper.toml", "--instances", "1000000", "--duration-s", "0.005", *CPU, "--out", "out-1e6"),
            Cmd("run", "studies/paper.toml", "--instances", "10000000", "--duration-s", "0.005", *CPU, "--out", "out-1e7"),
            Cmd(
                "run", "studies/paper.toml", "--instances", "100000", "--duration-s", "0.005",
                "--backend", "gpu", "--out", "out-gpu-1e5", gpu=True,
            ),
        ],
    ),
    Section(
        "bench",
        "Throughput",
        "`bench` with its defaults: every backend, the flop count, the measured peaks and the targets.",
        [Cmd("bench")],
    ),
    Section(
        "calibration-structures",
        "Each candidate model element, nested on base's best point",
        "`calibrate` from `studies/paper_backdrivable.toml` over every structure (base first; every "
        "other structure from base's best point, its own parameters at the element's absence), "
        "150 evaluations × 3 restarts each: per structure the targets met and the objective. About an "
        "hour on 2 cores (the coupled plant about 5 s an evaluation), so it runs only with `--slow`; "
        "without it the section says it was not run.",
        [Cmd("calibrate", "studies/paper_backdrivable.toml", "--evaluations", "150", "--restarts", "3", "--out", "out")],
        slow=True,
    ),
]


# ----------------------------------------------------------------------------------
# Running
# ----------------------------------------------------------------------------------


class Failure(Exception):
    pass


def run_one(binary, cmd, cwd):
    """Run one command in `cwd`; its output, exit status, wall time and peak RSS (KiB)."""
    out_path, err_path = cwd / ".stdout", cwd / ".stderr"
    with open(out_path, "wb") as out, open(err_path, "wb") as err:
        start = time.monotonic()
        p = subprocess.Popen([str(binary)] + cmd.args, cwd=cwd, stdout=out, stderr=err, stdin=subprocess.DEVNULL)
        while True:
            pid, status, usage = os.wait4(p.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() - start > TIMEOUT_S:
                p.kill()
                os.wait4(p.pid, 0)
                p.returncode = -9
                raise Failure(f"`{cmd.line()}` ran past {TIMEOUT_S} s; stopped")
            time.sleep(0.05)
        wall = time.monotonic() - start
    p.returncode = os.waitstatus_to_exitcode(status)
    text = lambda path: path.read_bytes().decode("utf-8", errors="replace")
    return text(out_path), text(err_path), p.returncode, wall, usage.ru_maxrss


def fence(text):
    """A code fence longer than any run of backticks in the text."""
    longest, run = 0, 0
    for ch in text:
        run = run + 1 if ch == "`" else 0
        longest = max(longest, run)
    return "`" * max(3, longest + 1)


def block(text):
    text = text.rstrip("\n")
    f = fence(text)
    return f"{f}text\n{text}\n{f}\n"


def adapters(binary):
    """The adapters `hexrobust devices --json` lists ([] when none)."""
    p = subprocess.run([str(binary), "devices", "--json"], capture_output=True, text=True)
    if p.returncode != 0:
        raise Failure(f"`hexrobust devices --json` exited with status {p.returncode}: {p.stderr.strip()}")
    try:
        return json.loads(p.stdout or "[]")
    except ValueError as e:
        raise Failure(f"`hexrobust devices --json` printed no JSON ({e}): {p.stdout[:200]!r}")


def preflight(binary):
    """Every command the sections use exists in the binary."""
    for name in sorted({c.args[0] for s in SECTIONS for c in s.cmds}):
        p = subprocess.run([str(binary), name, "--help"], capture_output=True, text=True)
        if p.returncode != 0:
            first = (p.stderr or p.stdout).strip().splitlines()[:1]
            raise Failure(
                f"the binary {binary} has no `{name}` command (`hexrobust {name} --help`: "
                f"{first[0] if first else 'status ' + str(p.returncode)}); the sections need it: "
                "build a hexrobust that has it, or give one with --binary"
            )


def git(*args):
    p = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
    return p.stdout.strip() if p.returncode == 0 else None


def machine(devs):
    cpu, mem = "unknown CPU", "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = f"{int(line.split()[1]) / 1024 / 1024:.1f} GiB"
                break
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count()
    gpus = ", ".join(f"{d.get('name')} ({d.get('backend')}, {d.get('device_type')})" for d in devs) or "none"
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return cpu, cores, mem, gpus, load


def measure(binary, keep_going=False, failures=None, slow=False):
    """The page's text. With `keep_going`, a command with an unexpected exit status is
    marked on the page and appended to `failures` instead of stopping the script."""
    if failures is None:
        failures = []
    binary = Path(binary).resolve()
    if not binary.is_file():
        raise Failure(f"no binary at {binary}")
    preflight(binary)
    devs = adapters(binary)
    commit = git("rev-parse", "HEAD") or "unknown (not a git checkout)"
    dirty = git("status", "--porcelain")
    version = subprocess.run([str(binary), "--version"], capture_output=True, text=True).stdout.strip()
    cpu, cores, mem, gpus, load = machine(devs)
    started = datetime.datetime.now(datetime.timezone.utc)
    t0 = time.monotonic()
    body = []
    for s in SECTIONS:
        body.append(f"## {s.name}\n\n**{s.title}.** {s.what}\n")
        if s.gpu and not devs:
            body.append("Not measured: `hexrobust devices` lists no GPU adapter on this machine.\n")
            print(f"[{s.name}] skipped: no adapter", file=sys.stderr)
            continue
        if s.slow and not slow:
            body.append(
                "Not run on this commit (`python3 docs/measurements.py --slow` runs it):\n\n```sh\n"
                + "\n".join(f"$ {c.line()}" for c in s.cmds)
                + "\n```\n"
            )
            print(f"[{s.name}] skipped: slow (--slow runs it)", file=sys.stderr)
            continue
        with tempfile.TemporaryDirectory(prefix=f"hexrobust-{s.name}-") as tmp:
            tmp = Path(tmp)
            shutil.copytree(ROOT / "studies", tmp / "studies")
            for cmd in s.cmds:
                if cmd.gpu and not devs:
                    body.append(f"`{cmd.line()}`: not run, no GPU adapter on this machine.\n")
                    continue
                print(f"[{s.name}] {cmd.line()}", file=sys.stderr, flush=True)
                out, err, status, wall, rss = run_one(binary, cmd, tmp)
                if status not in cmd.status:
                    tail = "\n".join(err.strip().splitlines()[-15:]) or "(nothing on standard error)"
                    why = (
                        f"section `{s.name}`: `{cmd.line()}` exited with status {status} "
                        f"(expected {' or '.join(map(str, cmd.status))}); its standard error ends:\n{tail}"
                    )
                    if not keep_going:
                        raise Failure(why)
                    failures.append(why)
                    print(f"[{s.name}] UNEXPECTED: {why}", file=sys.stderr, flush=True)
                    body.append(f"**Unexpected exit status {status}** (expected {' or '.join(map(str, cmd.status))}).\n")
                info = f"wall time {wall:.1f} s, peak resident memory {rss / 1024:.0f} MiB"
                if status:
                    info = f"exit status {status} (expected: the gate failed), " + info
                shown = block(out) if out.strip() else "(none)\n"
                body.append(f"```sh\n$ {cmd.line()}\n```\n\n{info}. Standard output:\n\n{shown}")
                if err.strip():
                    body.append(f"Standard error:\n\n{block(err)}")
            if s.extract:
                lines = s.extract(tmp)
                body.append(f"From the report's `summary.json`:\n\n{block(chr(10).join(lines))}")
    total = time.monotonic() - t0
    head = [
        "# Measurements\n",
        "Every figure hexrobust produces that the README and the guide refer to, measured on one "
        "build by [measurements.py](measurements.py); regenerate with `python3 docs/measurements.py` "
        "(`--list` shows the sections and their commands). Do not edit by hand.\n",
        f"- **Commit:** `{commit}`" + (" with uncommitted changes" if dirty else ""),
        f"- **Binary:** `{version}`",
        f"- **Date:** {started.strftime('%Y-%m-%d %H:%M UTC')}; all sections took {total / 60:.1f} min",
        f"- **Machine:** {cpu}, {cores} cores, {mem} memory; load average at the start {load}",
        f"- **GPU adapters** (`hexrobust devices`): {gpus}",
        "- Each section ran in a fresh temporary directory holding a copy of `studies/`; `--out` "
        "paths are relative to it.\n",
        "Sections: " + " · ".join(f"[{s.name}](#{s.name})" for s in SECTIONS) + "\n",
    ]
    return "\n".join(head) + "\n" + "\n".join(body)


def placeholder_page():
    """The page as committed before a build has been measured on the commit (kept so that
    the guide's links resolve): each section's heading and commands, no figures."""
    out = [
        "# Measurements\n",
        "**Not yet generated on this commit.** Regenerate with `python3 docs/measurements.py` "
        "(it builds the release binary and runs every section below; `--binary PATH` to measure "
        "another build, `--list` for the sections and their commands).\n",
    ]
    for s in SECTIONS:
        out.append(f"## {s.name}\n\n**{s.title}.** {s.what}\n")
        out.append("```sh\n" + "\n".join(f"$ {c.line()}" for c in s.cmds) + "\n```\n")
    return "\n".join(out)


def write_page(text):
    tmp = PAGE.with_name(f".{PAGE.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, PAGE)


def list_sections():
    for s in SECTIONS:
        cond = "  (only when `hexrobust devices` lists an adapter)" if s.gpu else ""
        print(f"{s.name}: {s.title}{cond}")
        for c in s.cmds:
            extra = []
            if c.status != (0,):
                extra.append(f"expects exit status {' or '.join(map(str, c.status))}")
            if c.gpu and not s.gpu:
                extra.append("only with an adapter")
            print(f"    {c.line()}" + (f"    ({'; '.join(extra)})" if extra else ""))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--binary", help="the hexrobust binary to measure [default: cargo build --release, then target/release/hexrobust]")
    ap.add_argument("--list", action="store_true", help="print the sections and their commands, run nothing")
    ap.add_argument("--slow", action="store_true", help="also run the sections marked slow (about an hour more)")
    ap.add_argument(
        "--keep-going",
        action="store_true",
        help="a command with an unexpected exit status is marked on the page, the rest still run, the page "
        "is written and the script exits 1",
    )
    a = ap.parse_args()
    if a.list:
        list_sections()
        return 0
    try:
        if a.binary:
            binary = Path(a.binary)
        else:
            print("cargo build --release", file=sys.stderr, flush=True)
            if subprocess.run(["cargo", "build", "--release"], cwd=ROOT).returncode != 0:
                raise Failure("`cargo build --release` failed")
            target = Path(os.environ.get("CARGO_TARGET_DIR") or ROOT / "target")
            binary = (ROOT / target if not target.is_absolute() else target) / "release" / "hexrobust"
        failures = []
        page = measure(binary, a.keep_going, failures, a.slow)
    except Failure as e:
        print(f"measurements.py: {e}\ndocs/measurements.md is left as it was.", file=sys.stderr)
        return 1
    write_page(page)
    print(f"wrote {PAGE.relative_to(ROOT)}", file=sys.stderr)
    for f in failures:
        print(f"measurements.py: {f}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
