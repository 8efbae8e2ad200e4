#!/usr/bin/env python3
"""The benchmark report: run every benchmark, then write docs/BENCHMARKS.md with its plots.

    python bench/report.py                      # everything (hours on 2 cores: speech_text)
    python bench/report.py --episodes 5 --chains 10 --only eval chains
    python bench/report.py --render-only        # rewrite the report from docs/report/*

Each part runs as its own process (its own script, which can also be run alone) and leaves
its JSON, PNGs and log in out/report/<part>/; its run.json and result JSON are kept in
docs/report/<part>/ (committed with the report, so any checkout can re-render it or re-run
one part and keep the others), its plots and videos in docs/img/. The report takes every
number from docs/report. A part that was not run is reported as such; a part whose run
fails (its log says why) leaves its earlier result there.

    eval     bench/eval_policy.py   customization and basic families, in-process sim
    open_loop bench/eval_open_loop.py   action error on stored demonstrations vs predicting 0
    chains   bench/eval_chains.py   CALVIN-style chains of 5, text and speech; r = 1, 5, 12, 20
    latency  bench/bench_policy_latency.py   chunk latency, actions/s, caches, policy_node memory
    voice    bench/bench_voice_id.py          speaker identification, false accepts, latency
    graph    bench/bench_graph.py             the whole ROS graph: ready time, memory, latency
    ros_eval bench/eval_graph.py              a part of the evaluation through the ROS graph
    speech_text bench/eval_policy.py    speech against text on the basic families, many scenes
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "out" / "report"
RESULTS = ROOT / "docs" / "report"  # each part's run.json and result file, kept
DOC = ROOT / "docs" / "BENCHMARKS.md"
IMG = ROOT / "docs" / "img"
DEFAULT_VLAS = "src/vlas_policy/checkpoints/default"
# The text-only VLA baseline: the recipe's VLA branch (`--export-vla`), kept with the
# repository for the report's VLA rows and not installed; while it is absent, none run.
DEFAULT_VLA = "src/vlas_policy/checkpoints/vla"
VIDEOS = 3  # episode videos copied into the report
PARTS = ("eval", "open_loop", "chains", "latency", "voice", "graph", "ros_eval", "speech_text")
PERSONAL = ("ownership", "preference", "compound", "two_stage")
BASIC = ("lift", "place_tray", "place_region", "push", "stack", "rotate")
ROWS = (  # customization table rows: (condition, label)
    ("vlas_rag", "VLAS (speech + Voice RAG)"),
    ("vlas_no_rag", "VLAS without RAG"),
    ("vla", "VLA (text)"),
    ("vla_rag", "VLA + RAG (text)"),
    ("vla_asr_rag", "VLA + ASR + RAG (faster-whisper)"),
)


def commands(a) -> dict[str, list[str]]:
    """Each part's command line as run.json records it: `python` and paths relative to the
    repository (the parts run there; the report is committed)."""
    py, out = "python", Path(os.path.relpath(OUT, ROOT))
    # The VLA rows need the recipe's VLA branch; without it the eval part runs the VLAS rows.
    vla = ["--vla", a.vla] if (ROOT / a.vla / "config.json").exists() else []
    return {
        "eval": [py, "bench/eval_policy.py", "--vlas", a.vlas, *vla, "--episodes",
                 str(a.episodes), "--conditions", "text", "speech", *(c for c, _ in ROWS),
                 "--threads", "2", "--out", str(out / "eval")],
        "open_loop": [py, "bench/eval_open_loop.py", "--vlas", a.vlas,
                      "--json", str(out / "open_loop" / "open_loop.json")],
        "chains": [py, "bench/eval_chains.py", "--vlas", a.vlas, "--chains", str(a.chains),
                   "--r", *map(str, a.chain_r), "--out", str(out / "chains")],
        "latency": [py, "bench/bench_policy_latency.py", "--checkpoint", a.vlas,
                    "--json", str(out / "latency" / "latency.json")],
        "voice": [py, "bench/bench_voice_id.py", "--json", str(out / "voice" / "voice.json")],
        "graph": [py, "bench/bench_graph.py", "--out", str(out / "graph" / "graph.json")],
        "ros_eval": [py, "bench/eval_graph.py", "--episodes", str(a.ros_episodes),
                     "--out", str(out / "ros_eval")],
        "speech_text": [py, "bench/eval_policy.py", "--vlas", a.vlas, "--episodes",
                        str(a.speech_text_episodes), "--conditions", "text", "speech",
                        "--families", *BASIC, "--threads", "2", "--out", str(out / "speech_text")],
    }  # fmt: skip


def weights_id(ckpt: str | Path) -> str:
    """A short digest of a checkpoint's weights and config.json: which checkpoint a part
    measured (the inference settings chosen after training, the carry height and the held
    peak, live in the config)."""
    path = ROOT / ckpt / "model.safetensors"
    if not path.exists():
        return "none"
    digest = hashlib.sha256(path.read_bytes())
    config = path.with_name("config.json")
    if config.exists():
        digest.update(config.read_bytes())
    return digest.hexdigest()[:12]


def weights_ids(ckpts) -> str:
    """The distinct checkpoints' digests, sorted and joined: each file hashed once."""
    return ", ".join(sorted({weights_id(c) for c in ckpts}))


def code_version() -> str:
    """The commit the parts run at, "+changes" when the tree differs from it."""

    def git(*args):
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout

    head = git("rev-parse", "--short", "HEAD").strip() or "unknown"
    return head + ("+changes" if git("status", "--porcelain", "--untracked-files=no") else "")


def run_parts(a) -> None:
    env = dict(os.environ, OMP_NUM_THREADS="2")
    weights, code = weights_id(a.vlas), code_version()
    for part in a.only or PARTS:
        # a clean folder: nothing of an earlier run reaches the report
        shutil.rmtree(OUT / part, ignore_errors=True)
        (OUT / part).mkdir(parents=True)
        cmd = commands(a)[part]
        print(f"[report] {part}: {' '.join(cmd)}", flush=True)
        t0 = time.monotonic()
        with open(OUT / part / "log.txt", "w") as log:
            rc = subprocess.call([sys.executable, *cmd[1:]], cwd=ROOT, env=env, stdout=log,
                                 stderr=subprocess.STDOUT)  # fmt: skip
        took = round(time.monotonic() - t0, 1)
        run = {"cmd": cmd, "rc": rc, "wall_s": took, "weights": weights, "code": code,
               "date": time.strftime("%Y-%m-%d", time.gmtime()), "machine": machine()}  # fmt: skip
        if "--vla" in cmd:
            run["vla_weights"] = weights_id(a.vla)
        (OUT / part / "run.json").write_text(json.dumps(run))
        if rc == 0:
            keep(part)
        kept = "" if rc == 0 else "; the report keeps the part's earlier result"
        print(f"[report] {part}: exit {rc} after {took} s (log: {OUT / part / 'log.txt'}){kept}")


def keep(part: str) -> None:
    """A part's run.json and result file from out/report to RESULTS, replacing what an
    earlier run of it left there."""
    shutil.rmtree(RESULTS / part, ignore_errors=True)
    (RESULTS / part).mkdir(parents=True)
    for name in ("run.json", RESULT_FILES[part]):
        if (OUT / part / name).exists():
            shutil.copyfile(OUT / part / name, RESULTS / part / name)


def import_eval(dirs: list[Path], part: str = "eval") -> None:
    """Merge results.json of separate eval_policy.py runs into `part`: for the eval part runs
    of disjoint families or conditions, for speech_text runs of disjoint episodes (its
    section counts the episodes, not the runs' summaries)."""
    merged: dict = {"summary": {}, "episodes": [], "skipped_expert_failed": {}, "cmds": []}
    checkpoints, vla_checkpoints = set(), set()
    for d in dirs:
        r = json.loads((d / "results.json").read_text())
        checkpoints.add(r["vlas"])
        if r.get("vla"):
            vla_checkpoints.add(r["vla"])
        for family, conds in r["summary"].items():
            merged["summary"].setdefault(family, {}).update(conds)
        merged["episodes"] += r["episodes"]
        merged["skipped_expert_failed"].update(r["skipped_expert_failed"])
        merged["episodes_per_family"] = r["episodes_per_family"]
        merged["wall_s"] = merged.get("wall_s", 0) + r["wall_s"]
        vla = f" --vla {r['vla']}" if r.get("vla") else ""
        first = f" --first-episode {r['first_episode']}" if r.get("first_episode") else ""
        conds = dict.fromkeys(c for family in r["summary"].values() for c in family)
        merged["cmds"].append(
            f"bench/eval_policy.py --vlas {r['vlas']}{vla}{first} --episodes "
            f"{r['episodes_per_family']} --conditions {' '.join(conds)} --families "
            f"{' '.join(r['summary'])} --out {d}"
        )
    from vlas_policy.evaluation import plot

    if part == "eval":
        plot(merged["summary"], OUT / "eval" / "success.png")  # every row of the runs in one
    (OUT / part / "results.json").write_text(json.dumps(merged, indent=1))
    newest = max((d / "results.json").stat().st_mtime for d in dirs)
    run = {"text": " and ".join(f"`python {c}`" for c in merged["cmds"]), "rc": 0,
           "wall_s": merged["wall_s"], "weights": weights_ids(checkpoints),
           "vla_weights": weights_ids(vla_checkpoints),
           "date": time.strftime("%Y-%m-%d", time.gmtime(newest)), "machine": machine()}  # fmt: skip
    (OUT / part / "run.json").write_text(json.dumps(run))
    keep(part)


def load(part: str, name: str) -> dict | None:
    path = RESULTS / part / name
    return json.loads(path.read_text()) if path.exists() else None


def ran(part: str) -> str:
    info = load(part, "run.json")
    if not info:
        return ""
    # Which checkpoint the part measured (the header names the shipped default's), when, at
    # which commit (runs before these were recorded lack them).
    weights = "" if part == "voice" else f", checkpoint {info.get('weights', 'not recorded')}"
    weights += "".join(f", {k} {info[k]}" for k in ("date", "code") if k in info)
    if "text" in info:
        return f"{info['text']} ({info['wall_s'] / 60:.0f} min{weights})"
    cmd = " ".join(Path(c).name if i == 0 else c for i, c in enumerate(info["cmd"]))
    cmd = cmd.replace(str(OUT), "out/report")
    return f"`{cmd}` ({info['wall_s'] / 60:.0f} min, exit {info['rc']}{weights})"


def pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def copy_plot(part: str, name: str) -> str:
    """The plot's link, copied to docs/img from the part's run here; with no run here (a
    checkout of the report) the copy docs/img already holds."""
    src, dst = OUT / part / name, IMG / f"{part}_{name}"
    if (OUT / part).exists():
        if not src.exists():
            return ""
        IMG.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
    return f"\n![{part} {name}](img/{part}_{name})\n" if dst.exists() else ""


def machine() -> str:
    cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                if ln.startswith("model name")), platform.processor())  # fmt: skip
    mem = int(Path("/proc/meminfo").read_text().split()[1]) / 2**20
    return f"{os.cpu_count()} cores ({cpu}), {mem:.0f} GiB RAM, no GPU, {platform.platform()}"


def md_table(head: list[str], rows: list[list]) -> list[str]:
    """Markdown table lines: the header, its rule, one line per row."""

    def line(cells) -> str:
        return "|" + "|".join(f" {c} " if str(c) else " " for c in cells) + "|"

    return [line(head), "|---" * len(head) + "|", *map(line, rows)]


def mean_known(vals: list) -> float | None:
    known = [v for v in vals if v is not None]
    return sum(known) / len(known) if known else None


def section_eval(r: dict) -> list[str]:
    s = r["summary"]
    voices = {e["voice"] for e in r["episodes"] if e["family"] in PERSONAL}
    rows, missing = [], []
    for cond, label in ROWS:
        cells = [s.get(f, {}).get(cond) for f in PERSONAL]
        if not any(cells):
            missing.append(label)
            continue
        vals = [c["rate"] if c else None for c in cells[:3]]
        two = cells[3]
        vals += [two["stage1_rate"] if two else None, two["rate"] if two else None]
        rows.append([label, *map(pct, vals), pct(mean_known(vals))])
    out = [f"{len(voices)} held-out voices, {r['episodes_per_family']} episodes per family "
           f"(skipped where the scripted expert fails the scene: {r['skipped_expert_failed'] or 'none'}); "
           f"held-out phrasings. {ran('eval')}", "",
           *md_table(["", "ownership", "preference", "compound", "multistage 1", "multistage 2",
                      "average"], rows),
           "", "Paper (VLAS, 7B, 39 voices): VLAS 94.7 / 84.6 / 100 / 100 / 66.7, average 86.5;"
           " VLA 19.2; VLAS without RAG 16.0; VLA + RAG 82.0.", ""]  # fmt: skip
    info = load("eval", "run.json") or {}
    vla_weights = info.get("vla_weights", "")
    if vla_weights and vla_weights == info.get("weights"):
        out += ["The VLA rows ran the VLAS weights themselves on the typed instruction (`--vla` "
                "= `--vlas`; stage III gave them the typed instruction in half of its samples), "
                "not a separately trained text-only VLA.", ""]  # fmt: skip
    elif vla_weights:
        out += [f"The VLA rows ran the separately trained text-only VLA (checkpoint "
                f"{vla_weights}): the recipe's VLA branch, every stage on typed "
                "instructions (src/vlas_policy/README.md, *The text-only VLA baseline*).", ""]  # fmt: skip
    if missing:
        why = "" if vla_weights else (
            f" (the run had no checkpoint for them: the VLA baseline is `--vla`, {DEFAULT_VLA} "
            "by default)")  # fmt: skip
        out += [f"Not run: {', '.join(missing)}{why}.", ""]
    basic = [f for f in BASIC if f in s]
    if basic:
        rows = text_speech_rows(basic, lambda f, cond: s[f].get(cond, {}).get("rate"))
        out += ["### Basic families (VLAS, text and speech instructions)", "",
                *md_table(["", *basic, "average"], rows), ""]  # fmt: skip
        from vlas_policy.evaluation import paired, paired_text

        both = paired(r["episodes"])
        if both:
            out += [f"{paired_text(both)} The target: speech within 3 points of text.", ""]
    out += section_failures(s)
    out += section_pointer(s)
    out += section_phrasings(s)
    out.append(copy_plot("eval", "success.png"))
    return out


def section_failures(summary: dict) -> list[str]:
    """Why the failed episodes failed (sim_bridge.tasks.FAILURES, the stage they ended on), as
    evaluation.summarize counted them per family and condition; nothing for a run from
    before it did."""
    from sim_bridge.tasks import FAILURES

    rows = [[f"{fam}, {cond}", *(cell["failure"].get(f, 0) for f in FAILURES)]
            for fam in BASIC + PERSONAL for cond, cell in sorted(summary.get(fam, {}).items())
            if cell.get("failure")]  # fmt: skip
    if not rows:
        return []
    return ["### Why episodes failed", "",
            "Episodes per failure, from what the objects did in the stage the episode ended on "
            "(`TaskMonitor.failure`): not grasped (nothing picked up), wrong object (another "
            "one picked up or moved), held (still in the jaws at the end), dropped (let go off "
            "the goal), untouched (a push or turn that moved nothing), short (moved, not far "
            "enough or the wrong way).", "",
            *md_table(["family, condition", *(f.replace("_", " ") for f in FAILURES)], rows), ""]  # fmt: skip


def section_pointer(summary: dict) -> list[str]:
    """Where the target pointer looked on each stage's first frame, as evaluation.summarize
    counted it per family and condition; nothing for a run from before it did."""
    rows = [[f"{fam}, {cond}", c["stages"], c["on_object"], c["wrong_object"], c["misread"]]
            for fam in BASIC + PERSONAL for cond, cell in sorted(summary.get(fam, {}).items())
            if (c := cell.get("pointer")) and c["stages"]]  # fmt: skip
    if not rows:
        return []
    return ["### Where the pointer began", "",
            "Stages begun, and those whose first frame the target pointer's most attended token "
            "showed the stage's object in (`evaluation.pointed_object`, the sim's label map, "
            "before the policy acts); of the wrong-object failures, those whose failed stage "
            "began on another object: misread from the start, the rest lost on the way.", "",
            *md_table(["family, condition", "stages", "on the object", "wrong object",
                       "misread at the start"], rows), ""]  # fmt: skip


def section_phrasings(summary: dict) -> list[str]:
    """Successes per phrasing, as evaluation.summarize counted them (the template of the first
    instruction; the evaluation's phrasings are held out of training): one table for the basic
    families, one for the personal ones; nothing for a run from before it counted them."""
    from vlas_policy.data.paraphrases import split_id, template
    from vlas_policy.evaluation import BASIC_CONDITIONS, PERSONAL_CONDITIONS

    out = []
    for families, conditions in ((BASIC, BASIC_CONDITIONS), (PERSONAL, PERSONAL_CONDITIONS)):
        said = {fam: {c.name: summary[fam][c.name]["phrasing"] for c in conditions
                      if summary.get(fam, {}).get(c.name, {}).get("phrasing")}
                for fam in families}  # fmt: skip
        conds = [c.name for c in conditions if any(c.name in by for by in said.values())]
        rows = []
        for fam, by in said.items():
            for tid in sorted({t for counts in by.values() for t in counts}, key=split_id):
                cells = [by.get(c, {}).get(tid) for c in conds]
                rows.append([fam.replace("_", " "), f"`{template(tid)}`",
                             *(f"{k['success']} of {k['n']}" if k else "-" for k in cells)])  # fmt: skip
        if rows:
            out += [*md_table(["family", "phrasing", *conds], rows), ""]
    if not out:
        return []
    return ["### Success by phrasing", "",
            "Episodes that succeeded, per template of the (first) instruction, typed or "
            "spoken; the evaluation's phrasings are never in the training data "
            "(vlas_policy/data/paraphrases.py).", "", *out]  # fmt: skip


def text_speech_rows(families, rate) -> list[list]:
    """The text and speech rows of a basic-family table, `rate(family, condition)` each cell
    (None: not run), then their mean."""
    rows = []
    for cond in ("text", "speech"):
        vals = [rate(f, cond) for f in families]
        rows.append([cond, *map(pct, vals), pct(mean_known(vals))])
    return rows


def section_speech_text(r: dict) -> list[str]:
    """The basic families' text and speech rows, counted from the episodes (the runs it
    merges cover different episodes of the same families), and their paired difference."""
    from vlas_policy.evaluation import paired, paired_text

    eps = [e for e in r["episodes"] if e["family"] in BASIC]
    got: dict[tuple[str, str], list[bool]] = {}
    seeds: dict[str, set] = {}
    for e in eps:
        got.setdefault((e["family"], e["condition"]), []).append(e["success"])
        seeds.setdefault(e["family"], set()).add(e["seed"])
    rows = text_speech_rows(BASIC, lambda f, cond: mean_known(got.get((f, cond), [])))
    scenes = sorted({len(v) for v in seeds.values()})
    out = [f"The basic families of the customization benchmark on more scenes: "
           f"{' to '.join(map(str, scenes))} per family, held-out voices and phrasings, each "
           f"scene typed and spoken. {ran('speech_text')}", "",
           *md_table(["", *BASIC, "average"], rows), ""]  # fmt: skip
    both = paired(eps)
    if both:
        out += [f"{paired_text(both)} The target: speech within 3 points of text.", ""]
    return out


def section_open_loop(r: dict) -> list[str]:
    dims = list(r["policy"])
    names = (("policy", "policy"), ("always 0", "zero"), ("policy, home pose", "policy_home"),
             ("always 0, home pose", "zero_home"))  # fmt: skip
    rows = [[name, *(f"{r[key][d]:.3f}" for d in dims)] for name, key in names if key in r]
    return [ran("open_loop"), "",
            f"Mean absolute error of the first chunk against the expert's next actions, "
            f"{r['n']} observations (actions in [-1, 1]), {r.get('n_home', 0)} of them at the "
            f"home pose (t = 0, where only the views and the instruction tell where to go):", "",
            *md_table(["", *dims], rows), ""]  # fmt: skip


def section_chains(r: dict) -> list[str]:
    rows = [[name, *map(pct, s["success_in_a_row"]), f"{s['len']:.2f}", s["n"], s["chunk_ms_mean"]]
            for name, s in r["rows"].items()]  # fmt: skip
    return [ran("chains"), "",
            *md_table(["row", 1, 2, 3, 4, 5, "Len", "chains", "ms/chunk"], rows),
            "", "Paper (r = 1, 5, 12, 20): Len 2.02, 3.70, 3.35, 0.70.",
            copy_plot("chains", "chains.png")]  # fmt: skip


def section_latency(r: dict) -> list[str]:
    setups = ("cached", "no_prefix", "none")
    rows = [[rr, *(v for k in setups for v in (row[k]["median_ms"], row[k]["actions_per_s"]))]
            for rr, row in r["chunks"].items()]  # fmt: skip
    once, full = r["per_instruction"], r["per_instruction_untrimmed"]
    out = [ran("latency"), ""]
    if "instruction" in r:
        out += [f"On the observations of the first {r['observations']} chunks of one evaluation "
                f"episode in closed loop (\"{r['instruction']}\", voice {r['voice']}), replayed "
                "for every set-up.", ""]  # fmt: skip
    out += [*md_table(["r", "cached ms/chunk", "actions/s", "no prefix cache ms", "actions/s",
                      "no caches ms", "actions/s"], rows),
           "", f"Per instruction: Whisper-base {once['whisper_ms']:.0f} ms for "
           f"{once['speech_tokens']} speech tokens trimmed to the clip, against "
           f"{full['whisper_ms']:.0f} ms for {full['speech_tokens']} with the full 30 s window.",
           f"Load average during the run: {r['load_average']:.1f}."]  # fmt: skip
    if "one_core_busy_ms" in r:
        busy = r["one_core_busy_ms"]
        out.append(f"With one core kept busy beside it (the cell's other nodes), r = 5 cached: "
                   f"{busy['1']} ms per chunk at 1 torch thread, {busy['2']} ms at 2 (policy_node "
                   f"runs 1).")  # fmt: skip
    if "decoding" in r:
        d = r["decoding"]
        out.append(f"Drafted decoding, r = 5 cached: {d['drafted']['median_ms']} ms per chunk in "
                   f"{d['drafted']['forwards']} forwards of the LLM, against "
                   f"{d['one_token']['median_ms']} ms in {d['one_token']['forwards']} one token "
                   f"per forward (the same tokens up to float rounding).")  # fmt: skip
    if "policy_node" in r:
        n = r["policy_node"]
        out.append(f"policy_node with the default checkpoint: {n['rss_running_mb']} MB resident "
                   f"while running (target <= 1536 MB), ready in {n['ready_s']} s.")  # fmt: skip
    return [*out, ""]


def gallery_row(g: dict) -> list:
    f = g["fixed"]
    return [g["speakers"], f"{g['threshold']:.4f}", pct(g["open_set_correct"]),
            pct(g["false_accept"]), pct(g["false_reject"]), pct(f["false_accept"]),
            pct(f["false_reject"])]  # fmt: skip


def section_voice(r: dict) -> list[str]:
    cal = r.get("calibration", {})
    out = [ran("voice"), "",
           "40 enrolled voices (probe commands never used for enrollment) and 20 strangers per "
           f"split; each step's threshold calibrated on other training voices ({cal.get('cal_draws')}"
           f" sets of {cal.get('cal_voices')} "
           f"{'different people' if cal.get('cal_people') else 'random voices'}, pooled) for "
           f"{pct(cal.get('target_fa'))}% false accepts. Targets: top-1 >= 98%, false accepts <= 2%.",
           ""]  # fmt: skip
    head = ["step", "threshold", "top-1", "open-set correct", "false accept", "false reject"]
    gallery_head = ["speakers", "threshold", "open-set correct", "false accept", "false reject",
                    "false accept at 40's", "false reject at 40's"]  # fmt: skip
    for split in (s for s in ("held_out", "held_out_people", "train") if s in r):
        rows = [[st["step"], f"{st['threshold']:.4f}",
                 *(pct(st[k]) for k in ("top1", "open_set_correct", "false_accept", "false_reject"))]
                for st in r[split]]  # fmt: skip
        out += [f"**{split.replace('_', '-')} voices**", "", *md_table(head, rows), ""]
        if f"{split}_gallery" in r:
            out += ["The shipped model with fewer of them enrolled (random subsets), at its "
                    "threshold for that many and at the 40-speaker one:", "",
                    *md_table(gallery_head, [gallery_row(g) for g in r[f"{split}_gallery"]]),
                    ""]  # fmt: skip
    lat, mem = r.get("latency", {}), r.get("node_memory", {})
    out += [f"Identification latency per clip: median {lat.get('median_ms')} ms, p95 "
            f"{lat.get('p95_ms')} ms (target <= 150 ms); voice_rag_node resident "
            f"{mem.get('rss_mb')} MB after {mem.get('answered')} clips (target <= 600 MB).", ""]  # fmt: skip
    return out


def section_graph(r: dict) -> list[str]:
    nodes = [[k, v] for k, v in sorted(r["rss_mb_per_process"].items())]
    paths = [[k, *(v.get(key) for key in ("context", "started", "tokens", "motion")),
              r.get("moved", {}).get(k, "")] for k, v in r["median_s"].items()]  # fmt: skip
    return [ran("graph"), "",
            f"Ready {r['ready_s']} s after start (target <= 30 s); all nodes together "
            f"{r['rss_mb_total']:.0f} MB resident (target <= 4096 MB); "
            f"{r['processes_left']} processes left after SIGINT.", "",
            *md_table(["node", "resident MB"], nodes),
            "", "Instruction to the graph's first reaction (median seconds, independent client):",
            "", *md_table(["path", "/vlas/context", "task started", "first chunk",
                           "first motion on /joint_cmd", "trials that moved"], paths),
            "", "A trial moved when a /joint_cmd after the task's first chunk was 1 mrad "
            "from the first one within the bench's 20 s; the motion medians are over those.",
            "", *([f"The sim ran at {r['sim_real_time_factor']} of real time over the trials "
                   "(its /clock against the wall; the detokenizer and the policy follow it)."]
                  if r.get("sim_real_time_factor") else []), ""]  # fmt: skip


def section_ros_eval(r: dict) -> list[str]:
    rows = [[fam, row["n"], pct(row["graph_rate"]), pct(row["inprocess_retrieved_rate"]),
             pct(row["inprocess_given_rate"]), pct(row["graph_identified_rate"]),
             pct(row["inprocess_identified_rate"]), pct(row["same_outcome_rate"])]
            for fam, row in r["families"].items()]  # fmt: skip
    out = [ran("ros_eval"), "",
           "VLAS with speech on the same episodes three ways: through the graph, in-process "
           "with the knowledge Voice RAG retrieves for the clip (what the graph does, without "
           "ROS), and in-process with the speaker's knowledge given (the evaluation's rows). "
           "Success %, the share of episodes whose speaker was identified, and the share "
           "where the graph and the in-process run with retrieved knowledge had the same "
           "outcome.", "",
           *md_table(["family", "episodes", "ROS graph", "in-process, retrieved",
                      "in-process, given", "identified (graph)", "identified (in-process)",
                      "same outcome"], rows)]  # fmt: skip
    if (OUT / "ros_eval").exists():
        videos = sorted((OUT / "ros_eval").glob("*.mp4"))[:VIDEOS]
        IMG.mkdir(parents=True, exist_ok=True)
        for v in videos:
            shutil.copyfile(v, IMG / v.name)
    else:  # a checkout of the report: the videos docs/img holds (only this part adds any)
        videos = sorted(IMG.glob("*.mp4"))
    if videos:
        out += ["", "Episode videos through the graph (static and wrist views side by side):", ""]
        out += [f"- [{v.stem}](img/{v.name})" for v in videos]
    return [*out, ""]


SECTIONS = (  # (title, part, result file, renderer)
    ("Customization benchmark (held-out voices, unseen scenes)", "eval", "results.json",
     section_eval),
    ("Open-loop action error on stored demonstrations", "open_loop", "open_loop.json",
     section_open_loop),
    ("CALVIN-style chains of 5 subtasks", "chains", "chains.json", section_chains),
    ("Policy efficiency", "latency", "latency.json", section_latency),
    ("Speaker identification", "voice", "voice.json", section_voice),
    ("The whole graph (scripts/cell.py)", "graph", "graph.json", section_graph),
    ("A part of the benchmark through the full ROS graph", "ros_eval", "ros_eval.json",
     section_ros_eval),
    ("Speech against text on many scenes", "speech_text", "results.json",
     section_speech_text),
)  # fmt: skip
RESULT_FILES = {part: name for _, part, name, _ in SECTIONS}


def render() -> str:
    runs = [load(part, "run.json") or {} for part in PARTS]
    # where the parts ran (kept in their run.json), else this machine
    machines = sorted({r["machine"] for r in runs if "machine" in r}) or [machine()]
    parts = [
        "# Benchmarks", "",
        f"Generated by `python bench/report.py` on {time.strftime('%Y-%m-%d')}; machine: "
        f"{'; '.join(machines)}. Every number below comes from docs/report/<part>/, made by the command "
        "each section names (parts can run alone: `--only`, `--import-eval`, "
        "`--import-speech-text`), with the digest "
        "of the policy checkpoint it measured (its weights and config); the shipped default's is "
        f"{weights_id(DEFAULT_VLAS)}.", "",
    ]  # fmt: skip
    for title, part, name, fn in SECTIONS:
        r = load(part, name)
        parts += [f"## {title}", "", *(fn(r) if r else ["Not run.", ""])]
    return "\n".join(parts).rstrip() + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", default=DEFAULT_VLAS)
    ap.add_argument("--vla", default=DEFAULT_VLA)
    ap.add_argument("--episodes", type=int, default=10, help="per family (eval)")
    ap.add_argument("--chains", type=int, default=20)
    ap.add_argument("--chain-r", type=int, nargs="*", default=[1, 5, 12, 20])
    ap.add_argument("--ros-episodes", type=int, default=8, help="per family (ros_eval)")
    ap.add_argument("--speech-text-episodes", type=int, default=100,
                    help="per family (speech_text)")  # fmt: skip
    ap.add_argument("--only", nargs="*", choices=PARTS, help="run only these parts")
    ap.add_argument("--render-only", action="store_true")
    ap.add_argument("--import-eval", nargs="*", type=Path, default=[],
                    help="use these eval_policy.py --out directories as the eval part")  # fmt: skip
    ap.add_argument("--import-speech-text", nargs="*", type=Path, default=[],
                    help="use these eval_policy.py --out directories as the speech_text part")  # fmt: skip
    a = ap.parse_args(argv)
    for part, dirs in (("eval", a.import_eval), ("speech_text", a.import_speech_text)):
        if dirs:
            shutil.rmtree(OUT / part, ignore_errors=True)
            (OUT / part).mkdir(parents=True)
            import_eval(dirs, part)
    if not a.render_only:
        run_parts(a)
    DOC.parent.mkdir(parents=True, exist_ok=True)
    text = render()
    DOC.write_text(text)
    for stale in IMG.glob("*"):  # an earlier run's plots and episodes
        if f"img/{stale.name}" not in text:
            stale.unlink()
    print(f"[report] wrote {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
