"""Generate ``docs/blocks.md``, the interface reference: every block, scenario and slot contract.

Run ``python tools/gen_blocks_doc.py`` after changing a block's variables, a
scenario or a slot contract; ``--check`` exits 1 (naming the first differing
line) when the committed file is stale, which ``tests/test_docs_blocks.py``
asserts. Sources, never retyped:

- every block's variables from its variable table (:class:`fmu.variables.VariableTable`
  of :func:`models.registry.make_block`: the same table that generates the FMU's
  modelDescription.xml and its C value references);
- every scenario's settings from ``cosim/scenarios/*.ssd`` (:func:`cosim.describe`)
  and the values of the parameter sets it binds that ship with the repository;
- the slot contracts from :func:`cosim.contracts.slots`;
- the channels and the paper's time base from :mod:`models.channels`, the
  paper's published errors from :data:`workflows.paper_table.PAPER`;
- the command line from ``armcosim``'s own parser.

The prose on what each block computes lives here (:data:`WHAT`), next to the
tables it introduces; the details are in each block's module docstring.
"""
from __future__ import annotations

import argparse
import difflib
import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
OUT = ROOT / "docs" / "blocks.md"

#: What each block computes (Markdown), by FMU name; the tables below each are generated.
WHAT = {
    "arm2dof": """\
The plant: a 2-DOF planar arm, revolute joints, point masses at the link tips, gravity
along -y; `q1` measured from the x-axis, `q2` relative to link 1 (`models/arm.py`,
`models/plant.py`):

    M(q) q'' + C(q, q') q' + G(q) = tau + d

    M11 = (m1+m2) l1^2 + m2 l2^2 + 2 m2 l1 l2 cos q2     M12 = M21 = m2 l2^2 + m2 l1 l2 cos q2
    M22 = m2 l2^2                                         h = m2 l1 l2 sin q2
    C(q,q') q' = [ -h (2 q1' q2' + q2'^2),  h q1'^2 ]
    G = [ (m1+m2) g l1 cos q1 + m2 g l2 cos(q1+q2),  m2 g l2 cos(q1+q2) ]

The states are the outputs `q[i]`, `dq[i]` themselves (`ddq[i]` is declared their
derivative). Co-simulation integrates with RK4 in whole substeps of at most
`solver_step`; model exchange offers directional derivatives of the generated equations.""",
    "trajectory": """\
The desired path: an ellipse `xd = xc + a cos(omega t)`, `yd = yc + b sin(omega t)`
(semi-axes `a`, `b` centred on `(xc, yc)`; the paper's 1.5 m by 1 m centred on the base),
turned into joint space by closed-form inverse kinematics (elbow branch
`qd2 = elbow * acos(...)`), `dqd = J^-1 xd'`, `ddqd = J^-1 (xd'' - J' dqd)`. `qd[1]` is
continuous (unwrapped through +-pi). One lap takes 2 pi / omega s. A path that leaves the
workspace is refused at initialization, saying where (`models/trajectory.py`).""",
    "pd": """\
`tau = Kp e + Kv e'` with `e = qd - q` (the paper's gains Kp = 200, Kv = 10 per joint).
Every controller has the same inputs (desired `qd, dqd, ddqd`; measured `q, dq`) and
outputs `tau[1..2]` and `e[1..2] = qd - q` (`models/controllers.py`).""",
    "computed_torque": """\
`tau = M^(q) (ddqd + Kv e' + Kp e) + C^(q, q') q' + G^(q)` with the model parameters
`m1_hat .. g_hat`; `mass_scale` multiplies `M^` (1: exact model, 0.4: the paper's mismatch).""",
    "adaptive": """\
The regressor controller (Slotine-Li form, the paper's eqs. 2-6), with `e~ = q - qd`:
`qr' = qd' - Lambda e~`, `s = q' - qr'`, `tau = Y(q, q', qr', qr'') theta^ - K s`,
`theta^' = -Gamma Y^T s`, from `theta0[1..5]`. The parameter vector is
`theta = [m2 l1 l2, m2 l2^2, m2 l2, (m1+m2) l1^2, (m1+m2) l1]` (true: [1 1 1 3 3]). With
`theta0` from offline recursive least squares (`armcosim train`) this block is the paper's
one-layer "neural network" controller.""",
    "sensors": """\
Measurement `z[1..6] = [q1, q2, q1', q2', q1'', q2'']`: sample-and-hold at `Ts`, additive
Gaussian noise of std `sigma[k]` from a deterministic generator seeded by `seed` (same
seed, same numbers, in every importer), then the fault slots `i = 1..4` in order:
`fault[i].sensor` picks the channel (0: unused), `fault[i].kind` the kind (table below),
active on `t_on <= t < t_off`. `fault_active[1..6]` is the truth per channel, so a run's
results carry their own truth (`models/sensors.py`).""",
    "fdi_pca": """\
The paper's detector, PCA parity space. Offline (`armcosim fit-fdi`), from fault-free laps:
normalise each channel, keep `Dp` principal components (paper: 3), the residual loadings
are the parity matrix `V`, `S^-1` the inverse covariance of `p = V^T z` on nominal data.
Online per sample: detection `T = p^T S^-1 p` against the chi-square limit at alpha
(paper: 0.1); isolation by the largest `DF_k = (v_k^T S^-1 p)^2 / (v_k^T S^-1 v_k)`;
`Q = |z - P P^T z|^2` against the Jackson-Mudholkar limit; `zhat` = `z` with the isolated
channel replaced by its reconstruction (when safe; `accommodate = false`: `zhat = z`
exactly). The fitted model enters as parameters, so one FMU serves every fit; the
defaults below are a placeholder (`models/fdi_pca.py`, `models/pca.py`, docs/FDI.md).""",
    "fdi_model": """\
Analytic redundancy from the arm model itself (beyond the paper): observers driven by the
torque balance `tau = M(q) q'' + C q' + G - d` (the commanded torque is an extra input) and
by the other channels, so a fault on one channel shows in its own residual. Same outputs
as `fdi_pca`, so either fills the `fdi` slot (`models/fdi_model.py`).""",
}

#: The sensors block's fault kinds (``fault[i].kind``).
FAULT_KINDS = (("1", "bias", "adds `size`"), ("2", "drift", "adds `size * (t - t_on)`"),
               ("3", "stuck", "holds the value measured at the slot's first active sample"),
               ("4", "gain", "multiplies by `1 + size`"))

#: Arrays with more elements than this are folded into one row (``V[1..18,1..17]``).
FOLD_OVER = 6


# ---------------------------------------------------------------- formatting
def _num(v, type_="Real") -> str:
    if v is None:
        return ""
    if type_ == "Boolean":
        return "true" if v else "false"
    if type_ == "Integer":
        return str(int(round(v)))
    return f"{float(v):.6g}"


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _table(header, rows) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return out


def _anchor(title: str) -> str:
    return re.sub(r"[^a-z0-9 _-]", "", title.lower()).strip().replace(" ", "-")


_INDEXED = re.compile(r"^(.*)\[(\d+(?:,\d+)*)\]$")


def _groups(rows):
    """Consecutive rows of one array (same base name, kind, type, unit, variability) -> groups."""
    groups = []
    for r in rows:
        m = _INDEXED.match(r["name"])
        key = (m.group(1) if m else None, r["causality"], r["variability"], r["type"], r["unit"])
        if groups and m and groups[-1][0] == key:
            groups[-1][1].append(r)
        else:
            groups.append((key if m else (None,), [r]))
    return groups


def _fold(members) -> dict:
    from cosim.contracts import fold_names

    first = members[0]
    starts = [m["start"] for m in members]
    if all(s == "" for s in starts):
        start = ""
    elif len(set(starts)) == 1:
        start = f"{starts[0]} (each)"
    else:
        vals = [float(s) for s in starts if s != ""]
        # an end within 1e-9 of the largest magnitude is rounding, not a value (a fitted inverse's
        # zero entries come out as +-1e-13, differently on another CPU): shown as 0
        tiny = 1e-9 * max(abs(v) for v in vals)
        lo, hi = (0.0 if abs(v) <= tiny else v for v in (min(vals), max(vals)))
        start = f"{_num(lo)} .. {_num(hi)}"
    common = os.path.commonprefix([m["description"] for m in members]).rstrip(" ,;:([{k")
    return dict(first, name=", ".join(fold_names([m["name"] for m in members])), start=start,
                description=f"{common} ({len(members)} values)")


def variable_rows(block) -> list[dict]:
    """The block's FMU variables as plain rows (name, causality, variability, type, unit, start, description)."""
    from fmu.description import _variability
    from fmu.variables import VariableTable

    table = VariableTable(block)
    rows = []
    for r in table.rows:
        start = _num(r.start, r.type) if r.start is not None and r.kind in ("parameter", "input") else ""
        rows.append({"name": r.name, "causality": r.causality, "variability": _variability(block, r),
                     "type": r.type, "unit": (r.unit or "1") if r.type == "Real" else "",
                     "start": start, "description": r.description})
    folded = []
    for key, members in _groups(rows):
        if key[0] is not None and len(members) > FOLD_OVER:
            folded.append(_fold(members))
        else:
            folded += members
    return folded


# ---------------------------------------------------------------- sections
def _intro() -> list[str]:
    from models import channels

    lines = [
        "# Interface reference: blocks, scenarios, slot contracts",
        "",
        "<!-- Generated by `python tools/gen_blocks_doc.py` from the variable tables, the scenario files and "
        "cosim/contracts.py; do not edit by hand (tests/test_docs_blocks.py checks it is current). -->",
        "",
        "Generated by `python tools/gen_blocks_doc.py` from the blocks' variable tables (the table that also "
        "generates each FMU's `modelDescription.xml` and C value references), the shipped scenario files "
        "`cosim/scenarios/*.ssd` and the slot contracts in `cosim/contracts.py`. Port and parameter names are "
        "an interface people script against: they do not change.",
        "",
        "- [Conventions](#conventions)",
        "- [Blocks](#blocks): " + ", ".join(f"[{n}](#{_anchor(n)})" for n in _block_names()),
        "- [Scenarios](#scenarios): " + ", ".join(f"[{n}](#{_anchor('scenario ' + n)})" for n in _scenario_names()),
        "- [Slot contracts](#slot-contracts): " + ", ".join(f"[{n}](#{_anchor('slot ' + n)})"
                                                           for n in _slot_names()),
        "- [Results files](#results-files)",
        "- [Command line](#command-line)",
        "",
        "## Conventions",
        "",
        "- **Names** follow the FMI 2.0 *structured* convention, 1-based: `q[1]`, `fault[2].size`, "
        "`V[3,2]`. In results, scripts and `--set`, a variable is `<component>.<variable>` "
        "(`plant.q[1]`, `sensors.fault[1].size`).",
        "- **Units** are SI (`rad`, `rad/s`, `rad/s2`, `N.m`, `m`, `s`, `kg`); `1` is dimensionless. Every "
        "variable has a description and a unit in `modelDescription.xml`.",
        "- **Parameters** are settable before initialization (`fixed`); `tunable` ones also between steps "
        "(the fault slots, the detectors' thresholds). **Inputs** have start values, so an unconnected input "
        "is well defined (the scenarios set the plant's disturbance `d` this way).",
        "- **Tracking error** `e = qd - q` (the sign the paper's PD numbers imply).",
        f"- **Time base**: sensors and detectors sample every {channels.SAMPLE_PERIOD * 1e3:g} ms; one lap of "
        f"the path is {channels.LAP:g} s, {channels.LAP_SAMPLES} samples (`models/channels.py`).",
        "- **Component names** in the shipped scenarios: " + ", ".join(f"`{n}`" for n in _slot_names()) + ".",
        "",
        "The measured channels (`sensors.z[k]`, the detectors' `z[k]` and `zhat[k]`):",
        "",
    ]
    lines += _table(["k", "signal", "unit", "default noise std"],
                    [(k, f"`{c}`", u, _num(s)) for k, (c, u, s) in
                     enumerate(zip(channels.CHANNELS, channels.UNITS, channels.SIGMA_DEFAULT), 1)])
    return lines + [""]


def _block_names():
    from models.registry import block_names
    return block_names()


def _scenario_names():
    from cosim.api import _order, scenarios
    return _order(scenarios())


def _slot_names():
    from cosim.contracts import SLOT_NAMES
    return list(SLOT_NAMES)


def _blocks() -> list[str]:
    from fmu import codegen
    from models.registry import make_block

    lines = ["## Blocks", "", "One FMU each, `armcosim build` writes `<name>.fmu` to the build root's `fmus/` "
             "(`armcosim where`). Columns: causality, variability (`fixed`/`tunable` parameters; `continuous` "
             f"or `discrete` values), type, unit, start value. Arrays of more than {FOLD_OVER} elements are "
             "one row (start: the range of the defaults).", ""]
    for name in _block_names():
        block = make_block(name)
        kinds = ["co-simulation"]
        if codegen.model_exchange(block):
            kinds.append("model exchange" + (" with directional derivatives" if codegen.has_jvp(block) else ""))
        sampled = f"; sampled every `{block.sample_period}`" if block.sample_period else ""
        lines += [f"### {name}", "", f"`{name}.fmu`: {block.description}. FMI 2.0 {' and '.join(kinds)}{sampled}.",
                  "", WHAT.get(name, ""), ""]
        if name == "sensors":
            lines += _table(["`fault[i].kind`", "fault", "effect while active"], FAULT_KINDS) + [""]
        rows = variable_rows(block)
        lines += _table(["name", "causality", "variability", "type", "unit", "start", "description"],
                        [(f"`{r['name']}`", r["causality"], r["variability"], r["type"], r["unit"], r["start"],
                          r["description"]) for r in rows])
        lines.append("")
    return lines


def _connections(desc) -> list[str]:
    """Connections folded per (source, target) component pair; renamed ones one by one."""
    from cosim.contracts import fold_names

    pairs: dict = {}
    out = []
    for c in desc.connections:
        extra = []
        if c.break_loop:
            extra.append("loop broken here (left limit)")
        if c.factor is not None or c.offset is not None:
            extra.append(f"x {c.factor if c.factor is not None else 1:g} + {c.offset or 0:g}")
        if c.start_connector == c.end_connector and not extra:
            pairs.setdefault((c.start_element, c.end_element), []).append(c.start_connector)
        else:
            note = f" ({'; '.join(extra)})" if extra else ""
            out.append(f"`{c.start_element}.{c.start_connector}` -> `{c.end_element}.{c.end_connector}`{note}")
    folded = [f"{a} -> {b}: " + ", ".join(f"`{n}`" for n in fold_names(names)) for (a, b), names in pairs.items()]
    return folded + out


def _binding_text(comp) -> list[str]:
    lines = []
    for b in comp.bindings:
        if b.source:            # a shipped scenario's sets live in the build root, fitted there
            maker = {"params/nn_theta.ssv": "`armcosim train`"}.get(b.source, "`armcosim fit-fdi`")
            lines.append(f"parameter set `{b.source}` of the build root (made by {maker}, on demand)")
        elif b.values:          # (a source's values are whatever this machine fitted: not the interface)
            lines.append(", ".join(f"`{k}` = {f'{v:.10g}' if isinstance(v, float) else v}"
                                   for k, v in b.values.items()))
    return lines


def _scenarios() -> list[str]:
    import cosim
    from workflows.paper_table import PAPER

    lines = ["## Scenarios", "", "The shipped scenarios (`armcosim scenarios`; `cosim/scenarios/<name>.ssd`, "
             "written by `tools/gen_scenarios.py`, which derives every number). `fmus/...` and `params/...` "
             "resolve against the build root; a missing FMU or parameter set is made when a scenario needs it. "
             "The paper's steady-state errors `qd - q` are its published numbers (reference only; "
             "docs/REPRODUCTION.md compares them with ours).", ""]
    for name in _scenario_names():
        desc = cosim.describe(name)
        lines += [f"### scenario {name}", "", f"{desc.description}.", ""]
        lines.append(f"- run: {_num(desc.start_time)} .. {_num(desc.stop_time)} s, base step "
                     f"{_num(desc.step_size)} s, master Gauss-Seidel unless `--algorithm jacobi`")
        if name in PAPER:
            e1, e2 = PAPER[name]
            lines.append(f"- the paper's steady-state error: q1 {e1:g} deg, q2 {e2:g} deg")
        lines.append("- what the scenario file says it sets:")
        lines += [f"  - {s}" for s in desc.sets]
        lines += ["", "| component | FMU | step (s) | bound values |", "|---|---|---|---|"]
        for comp in desc.components:
            bound = "; ".join(_binding_text(comp)) or "(the FMU's defaults)"
            lines.append(f"| `{comp.name}` | `{comp.source}` | {_num(comp.step_size) if comp.step_size else '(base)'} "
                         f"| {_cell(bound)} |")
        lines += ["", "Connections:", ""] + [f"- {c}" for c in _connections(desc)] + [""]
    return lines


def _slots() -> list[str]:
    from cosim.contracts import slots

    lines = ["## Slot contracts", "", "What an FMU must offer to fill a component of the shipped scenarios "
             "(`cosim/contracts.py`). `armcosim check-block SLOT FILE.fmu` holds any FMU to it, "
             "`armcosim run SCENARIO --use COMPONENT=FILE.fmu` swaps it in; the master checks the ports of every "
             "shipped scenario's components at load time. A *required* port must exist with this causality, "
             "type and unit; an *optional* one may be missing (a connection into a missing input is dropped "
             "with a note).", ""]
    for name, slot in slots().items():
        d = slot.as_dict()
        lines += [f"### slot {name}", "",
                  f"{d['description'].capitalize()}. Communication step {_num(d['step'])} s; "
                  f"{'a sampled block may fill it' if d['may_be_sampled'] else 'needs a continuous block'}; "
                  f"in scenarios {', '.join(d['scenarios'])}.", ""]
        lines += _table(["port", "causality", "type", "unit", "required", "description"],
                        [(f"`{p['name']}`", p["causality"], p["type"], p["unit"] or "", "yes" if p["required"] else
                          ("optional" + (f" (connected in {', '.join(p['needed_by'])})" if p["needed_by"] else "")),
                          p["description"]) for p in d["ports"]])
        if d["parameters"]:
            lines += ["", "Parameters the scenarios use:", ""]
            lines += _table(["parameter", "type", "unit", "bound by", "description"],
                            [(f"`{p['name']}`", p["type"], p["unit"] or "", ", ".join(p["bound_by"]) or "",
                              p["description"]) for p in d["parameters"]])
        b = d["behaviour"]
        lines += ["", f"Behaviour (checked in {', '.join(b['scenarios'])}): {b['summary']}.", ""]
        if b["tolerances"]:
            lines += _table(["tolerance", "value", "unit", "why"],
                            [(t["name"], _num(t["value"]), t["unit"], t["why"]) for t in b["tolerances"]])
        lines.append("")
    return lines


def _results() -> list[str]:
    return ["## Results files", "",
            "`armcosim run --out FILE` (and `System.simulate(out=...)`, `Results.to_csv` / `to_parquet`):",
            "",
            "- **CSV**: first column `time`, then one column per recorded variable named "
            "`<component>.<variable>`; one row per communication point, the row at `t` holding the values at "
            "`t`. Reals in shortest round-trip form (read back bit for bit), Integers as integers, Booleans "
            "as 0/1.",
            "- **Parquet** (`.parquet`, `.pq`): the same columns, typed (float64, int32, bool).",
            "- By default every output of every component is recorded; `--record-every K` keeps every K-th row "
            "and the last. A run that fails or is interrupted keeps the rows so far.",
            "- `cosim.read_results(path)` reads either; `armcosim evaluate` reads an FDI run's record. A file "
            "written by hand or by another tool is held to the same form: a row of another length, a cell that "
            "is not a number, a column named twice or a time that goes back is refused by line and column "
            "(a repeated time is a row, e.g. at an event), and `evaluate` refuses a fault truth, `alarm` or "
            "`faulty` value other than 0 or 1 and a `sensor` other than 0..6.", ""]


def _command_line() -> list[str]:
    os.environ["COLUMNS"] = "100"            # argparse wraps usage lines by the terminal's width
    from cosim.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help for a in sub._choices_actions}
    lines = ["## Command line", "", "`armcosim` (also `python -m cosim`); `armcosim COMMAND --help` says "
             "more. Output paths are checked before any work; a user mistake is one line and exit 1.", ""]
    for name in sorted(sub.choices):
        usage = " ".join(sub.choices[name].format_usage().split())
        lines += [f"- **{name}**: {helps.get(name, '')}", "", "  ```text", f"  {usage}", "  ```", ""]
    return lines


def render() -> str:
    """The whole of docs/blocks.md."""
    lines = _intro() + _blocks() + _scenarios() + _slots() + _results() + _command_line()
    text = "\n".join(lines)
    text = re.sub(r"\n{3,}", "\n\n", text).rstrip() + "\n"
    return text


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="exit 1 if docs/blocks.md is not current (writes nothing)")
    p.add_argument("--out", default=str(OUT), help=f"where to write (default {OUT.relative_to(ROOT)})")
    args = p.parse_args(argv)
    text = render()
    target = Path(args.out)
    if args.check:
        old = target.read_text() if target.is_file() else ""
        if old == text:
            print(f"{target}: current")
            return 0
        diff = list(difflib.unified_diff(old.splitlines(), text.splitlines(), "committed", "generated", n=0,
                                         lineterm=""))
        print(f"{target} is stale; regenerate with `python tools/gen_blocks_doc.py`. First differences:",
              *diff[:12], sep="\n")
        return 1
    target.write_text(text)
    print(f"wrote {target} ({len(text.splitlines())} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
