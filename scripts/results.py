#!/usr/bin/env python3
"""Writes docs/results.md from the JSON under docs/results/ (so its figures are never edited
by hand):

- model-eval-NAME.json   `deformstream model eval --json` of model NAME
- fast-motion-NAME.json  `scripts/fast-motion-suite` summary.json of the evaluation suite
- dev-NAME.json          the same for the development suite (SUITE=suite/dev.tsv)
- bench-NAME.json        `deformstream bench --json` of one run (NAME says what was run)
- peer-cpd-NAME.json     `scripts/peer-cpd` on recording NAME (deformstream beside pycpd)
- people-NAME.json       `scripts/people-suite` summary.json (NAME: dev or heldout)
- spread-NAME.json       `scripts/suite_spread.py`: a suite's results over sensor-noise seeds
- body-shapes-NAME.json  `scripts/body-shape-suite` summary.json (NAME: the height given)
- body-heights-NAME.json `scripts/height-suite` summary.json (NAME: the view, full)

    scripts/results.py            # rewrite docs/results.md
    scripts/results.py --check    # exit 1 if docs/results.md is not what the JSON gives
"""
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from suite_table import markdown_table  # noqa: E402  (the suite's one table format)

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
OUT = ROOT / "docs" / "results.md"


def suite_table(summary):
    return markdown_table(summary["recordings"], summary["suite"]).rstrip("\n")


def model_table(reports):
    lines = [
        "| model | input | Dec(Enc(x)) mean cm | p95 | refined mean cm | p95 |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in reports:
        for inp in ["partial", "full", "cropped"]:
            x = r[inp]
            lines.append(
                f"| {name} | {inp} | {x['mean_cm']:.2f} | {x['p95_cm']:.2f} | "
                f"{x['refined_mean_cm']:.2f} | {x['refined_p95_cm']:.2f} |"
            )
    return "\n".join(lines)


def height_table(reports):
    """Partial inputs by the body's standing height (reports that have the bands)."""
    lines = [
        "| model | standing height | bodies | Dec(Enc(x)) mean cm | refined mean cm |",
        "|---|---|---|---|---|",
    ]
    for name, r in reports:
        for b in r.get("by_height", []):
            lo, hi = b["from_m"], b["to_m"]
            band = (f"below {hi:.2f} m" if lo <= 0 else f"{lo:.2f} m and up" if hi >= 3
                    else f"{lo:.2f}–{hi:.2f} m")
            lines.append(f"| {name} | {band} | {b['examples']} | {b['mean_cm']:.2f} | "
                         f"{b['refined_mean_cm']:.2f} |")
    return "\n".join(lines)


def bench_table(reports):
    """One row per `bench --json` report: speed, latency and what keeping up cost."""

    def lat(r, stage):
        return next((x for name, x in r["latency"] if name == stage), None)

    def fit(r):
        f = r.get("fit")
        return f"{f['inlier_ratio_mean']:.3f}, {f['median_residual_mm_p50']:.1f}" if f else "–"

    def growth(r):
        a, b = r.get("rss_settled_mib", 0), r.get("rss_end_mib", 0)
        return f"{a:.0f} → {b:.0f} MiB ({100 * (b / a - 1):+.1f} %)" if a else "–"

    def ms(x, key):
        return f"{x[key]:.1f}" if x and x["count"] else "–"

    lines = [
        "| run | paced | frames | fps | end-to-end p50 / p99 / max ms | register p50 / p95 ms "
        "| cold start p50 ms | passed over | searching | fit: inlier ratio, median residual mm "
        "| peak RSS MiB | RSS after 100 frames → end | load before, after |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in reports:
        e2e, reg, cold = lat(r, "end_to_end"), lat(r, "register"), lat(r, "register.cold_start")
        lines.append(
            f"| {name} | {'30 Hz' if r['realtime'] else 'no'} | {r['frames']} | {r['fps']:.1f} "
            f"| {ms(e2e, 'p50_ms')} / {ms(e2e, 'p99_ms')} / {ms(e2e, 'max_ms')} "
            f"| {ms(reg, 'p50_ms')} / {ms(reg, 'p95_ms')} | {ms(cold, 'p50_ms')} "
            f"| {r['passed_over']} | {r['searching']} | {fit(r)} | {r['peak_rss_mib']:.0f} "
            f"| {growth(r)} | {r['load_before']:.2f}, {r['load_after']:.2f} |"
        )
    return "\n".join(lines)


def peer_table(reports):
    lines = [
        "| recording | tracker | frames | ms / frame p50 | mean cm | median cm | < 5 cm |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in reports:
        for row in r["rows"]:
            e = row["euclidean"]
            lines.append(
                f"| {name} | {row['tracker']} | {row['frames']} | {row['ms_p50']:.1f} "
                f"| {e['mean_cm']:.2f} | {e['median_cm']:.2f} | {100 * e['under_5cm']:.1f} % |"
            )
    return "\n".join(lines)


def people_table(rows):
    lines = [
        "| scenario | person | geodesic cm | alone cm | ratio | < 5 cm | tracked | ids | switches | merged | missed | fps |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        motion = r["motion"].rsplit("/", 1)[-1]
        lines.append(
            f"| {r['scenario']} | {r['person']} {motion} / {r['shape']} | {r['geodesic_cm']:.2f} "
            f"| {r['alone_cm']:.2f} | {r['ratio']:.2f} | {100 * r['under_5cm']:.1f} % "
            f"| {r['tracked']}/{r['in_view']} | {','.join(map(str, r['ids'])) or '-'} "
            f"| {r['switches']} | {100 * r['merged']:.2f} % | {r['missed']} | {r['fps']:.1f} |"
        )
    return "\n".join(lines)


def body_shape_table(summary):
    """One row per body: its height, the track with the template's height and with its own."""
    lines = [
        "| body | shape | height m | given m | template's height: cm, < 5 cm | own height: cm, < 5 cm |",
        "|---|---|---|---|---|---|",
    ]
    rows = summary["recordings"]
    for r in rows:
        t, o = r["template"], r["own"]
        lines.append(
            f"| {r['name']} | `{r['shape']}` | {r['height_m']:.3f} | {r['given_m']:.3f} "
            f"| {t['geo_mean_cm']:.2f}, {100 * t['under_5cm']:.1f} % "
            f"| {o['geo_mean_cm']:.2f}, {100 * o['under_5cm']:.1f} % |"
        )
    n = max(1, len(rows))
    mean = {k: sum(r[k]["geo_mean_cm"] for r in rows) / n for k in ("template", "own")}
    worst = {k: max(r[k]["geo_mean_cm"] for r in rows) for k in ("template", "own")}
    lines.append(
        f"| all {len(rows)} | | | | mean {mean['template']:.2f}, worst {worst['template']:.2f} "
        f"| mean {mean['own']:.2f}, worst {worst['own']:.2f} |"
    )
    return "\n".join(lines)


def body_height_table(summary):
    """One row per body: true and estimated height, the track with the template's height and
    with the estimate."""
    lines = [
        "| body | set | motion | height m | estimated m | error cm "
        "| template's height: cm, < 5 cm | estimated height: cm, < 5 cm |",
        "|---|---|---|---|---|---|---|---|",
    ]
    rows = summary["recordings"]
    for r in rows:
        t, e = r["template"], r["estimate"]
        h = e["subject_height_m"]
        est = f"{h:.3f} | {100 * (h - r['height_m']):+.1f}" if h is not None else "none | –"
        lines.append(
            f"| {r['name']} | {r['set']} | {r['motion']} | {r['height_m']:.3f} | {est} "
            f"| {t['geo_mean_cm']:.2f}, {100 * t['under_5cm']:.1f} % "
            f"| {e['geo_mean_cm']:.2f}, {100 * e['under_5cm']:.1f} % |"
        )
    for set_ in sorted({r["set"] for r in rows}) + ["all"]:
        sel = [r for r in rows if set_ in ("all", r["set"])]
        errs = [abs(r["estimate"]["subject_height_m"] - r["height_m"])
                for r in sel if r["estimate"]["subject_height_m"] is not None]
        within = sum(e <= 0.03 for e in errs)
        mean = {k: sum(r[k]["geo_mean_cm"] for r in sel) / len(sel) for k in ("template", "estimate")}
        worst = {k: max(r[k]["geo_mean_cm"] for r in sel) for k in ("template", "estimate")}
        lines.append(
            f"| {set_}: {len(sel)} | | | | {within} within 3 cm "
            f"| mean {100 * sum(errs) / max(1, len(errs)):.1f} "
            f"| mean {mean['template']:.2f}, worst {worst['template']:.2f} "
            f"| mean {mean['estimate']:.2f}, worst {worst['estimate']:.2f} |"
        )
    return "\n".join(lines)


def spread_table(report):
    n = len(report["configs"][0]["runs"])
    head = " | ".join(f"noise seed +{1000 * i}" for i in range(n))
    lines = [
        f"| configuration | {head} | worst recording per run |",
        "|---|" + "---|" * n + "---|",
    ]
    for c in report["configs"]:
        cells = " | ".join(
            f"{r['geo_mean_cm']:.2f} cm, {100 * r['under_5cm']:.1f} % < 5 cm, "
            f"{100 * r['redetection_share']:.0f} % re-detected, {r['lost']} lost"
            for r in c["runs"]
        )
        worst = ", ".join(f"{r['worst']['name']} {r['worst']['geo_mean_cm']:.1f}" for r in c["runs"])
        lines.append(f"| {c['config']} | {cells} | {worst} |")
    return "\n".join(lines)


def load(prefix):
    return [
        (p.stem[len(prefix):], json.loads(p.read_text()))
        for p in sorted(RESULTS.glob(f"{prefix}*.json"))
    ]


def render():
    parts = [
        "# Results",
        "",
        "Generated by `scripts/results.py` from the JSON in `docs/results/`; do not edit by hand.",
        "How each was measured (machine, load, settings) is in `docs/experiments/fast-motion.md`.",
        "",
    ]
    models = load("model-eval-")
    if models:
        parts += [
            "## `model eval` on the held-out set",
            "",
            f"Set: {models[0][1]['set']}.",
            "",
            model_table(models),
            "",
        ]
        if any(r.get("by_height") for _, r in models):
            parts += ["Single-view partial inputs by the body's standing height:", "",
                      height_table(models), ""]
    for prefix, title in [
        ("fast-motion-", "Fast-motion suite (held-out clips)"),
        ("dev-", "Development suite (training clips)"),
    ]:
        for name, summary in load(prefix):
            parts += [f"## {title}: {name}", "", suite_table(summary), ""]
    for name, report in load("spread-"):
        parts += [
            f"## Spread over sensor-noise seeds: {report['suite']} suite",
            "",
            "The same motions, shapes and views rendered with other sensor noise "
            "(`SEED_OFFSET` of `scripts/fast-motion-suite`); suite geodesic mean, share under "
            "5 cm, re-detected frames and lost frames of each run.",
            "",
            spread_table(report),
            "",
        ]
    for name, summary in load("body-shapes-"):
        parts += [
            f"## Bodies of every size (`scripts/body-shape-suite`): {name}",
            "",
            "`arms` rendered with each body, geodesic mean and share under 5 cm of the warm "
            "track, with the template's height (the default) and with `--subject-height` at "
            f"{summary['height_factor']:g} × the body's own. Measured in "
            "`docs/experiments/body-shape.md`.",
            "",
            body_shape_table(summary),
            "",
        ]
    for name, summary in load("body-heights-"):
        parts += [
            f"## The subject's height, estimated (`scripts/height-suite`): {name} body",
            "",
            "Full-body renders (3 m), each tracked with the template's height (the default) and "
            "with `--subject-height estimate`: the height it held after 30 full-body frames "
            "against the truth, and the geodesic mean and share under 5 cm of the warm track "
            "either way. The sets and how they were used: `suite/body-heights.tsv`; the method: "
            "`docs/experiments/body-shape.md`.",
            "",
            body_height_table(summary),
            "",
        ]
    benches = load("bench-")
    if benches:
        parts += [
            "## Speed: `deformstream bench`",
            "",
            f"{benches[0][1]['cpus']} CPUs; how each was run: `docs/experiments/live-latency.md`.",
            "",
            bench_table(benches),
            "",
        ]
    for name, rows in load("people-"):
        parts += [
            f"## Several people (`scripts/people-suite`): {name}",
            "",
            "Each person's geodesic error in the scene and rendered alone on the same path; "
            "identity switches, merged points and missed person-frames are the scene's. "
            "Scenarios and how they were used: `docs/experiments/several-people.md`.",
            "",
            people_table(rows),
            "",
        ]
    peers = load("peer-cpd-")
    if peers:
        parts += [
            "## Beside a peer: pycpd non-rigid CPD (`scripts/peer-cpd`)",
            "",
            "Euclidean correspondence error on the rest template, as `eval` scores it; CPD "
            "starts from the true pose, deformstream cold-starts. Setup and parameters: "
            "`docs/experiments/live-latency.md`.",
            "",
            peer_table(peers),
            "",
        ]
    return "\n".join(parts)


def main():
    text = render()
    if "--check" in sys.argv[1:]:
        if not OUT.is_file() or OUT.read_text() != text:
            sys.exit("docs/results.md is out of date: run scripts/results.py")
        return
    OUT.write_text(text)
    print(f"wrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
