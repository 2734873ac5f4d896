"""modelDescription.xml (FMI 2.0) from a block's variable table."""
from __future__ import annotations

from xml.sax.saxutils import quoteattr

from fmu import codegen
from fmu.units import base_exponents
from fmu.variables import VariableTable

GENERATION_TOOL = "armcosim fmu 0.1"
SOURCE_FILES = ("fmi2Functions.c", "instance.c", "model_functions.c")


def _num(v: float, type_: str) -> str:
    if type_ == "Boolean":
        return "true" if v else "false"
    if type_ == "Integer":
        return str(int(round(v)))
    return repr(float(v))


def _variability(block, r) -> str:
    if r.kind == "parameter":
        return "tunable" if r.tunable else "fixed"
    if r.type != "Real":
        return "discrete"
    if r.kind == "output" and block.discrete_states:
        return "discrete"
    return "continuous"


def _attributes(block, r) -> list[str]:
    """name, valueReference, description, causality, variability, initial (FMI 2 and 3 alike)."""
    attrs = [f'name={quoteattr(r.name)}', f'valueReference="{r.vr}"',
             f'description={quoteattr(r.description)}', f'causality="{r.causality}"',
             f'variability="{_variability(block, r)}"']
    if r.kind == "parameter":
        attrs.append('initial="exact"')
    elif r.kind != "input":
        attrs.append('initial="calculated"')
    return attrs


def _scalar_variable(block, table, r) -> str:
    attrs = _attributes(block, r)
    inner = []
    if r.start is not None and r.kind in ("parameter", "input"):
        inner.append(f'start="{_num(r.start, r.type)}"')
    if r.type == "Real":
        inner.append(f'unit={quoteattr(r.unit or "1")}')
        if r.derivative_of >= 0:
            inner.append(f'derivative="{table.state_variable(r.derivative_of).vr + 1}"')
    return (f'    <ScalarVariable {" ".join(attrs)}>\n'
            f'      <{r.type} {" ".join(inner)}/>\n    </ScalarVariable>')


def _unit_definitions(table) -> str:
    units = sorted({r.unit or "1" for r in table.rows if r.type == "Real"})
    out = ["  <UnitDefinitions>"]
    for u in units:
        exps = base_exponents(u)
        base = " ".join(f'{b}="{e}"' for b, e in sorted(exps.items()))
        out.append(f'    <Unit name={quoteattr(u)}><BaseUnit {base}/></Unit>' if base
                   else f'    <Unit name={quoteattr(u)}><BaseUnit/></Unit>')
    out.append("  </UnitDefinitions>")
    return "\n".join(out)


def _unknowns(tag, items, deps) -> str:
    if not items:
        return ""
    rows = []
    for r in items:
        d = deps.get(r.vr)
        dep = "" if d is None else f' dependencies="{" ".join(str(v + 1) for v in d)}"'
        rows.append(f'      <Unknown index="{r.vr + 1}"{dep}/>')
    return f"    <{tag}>\n" + "\n".join(rows) + f"\n    </{tag}>\n"


def _shared_sections(table, stop_time, step_size) -> list[str]:
    """UnitDefinitions, LogCategories and DefaultExperiment: the same in FMI 2 and 3."""
    return [_unit_definitions(table),
            '  <LogCategories>\n    <Category name="logStatusError" description="errors and misuse"/>\n'
            '    <Category name="logAll" description="everything"/>\n  </LogCategories>',
            f'  <DefaultExperiment startTime="0.0" stopTime="{stop_time!r}" stepSize="{step_size!r}"/>']


def _structure(block, table):
    """The ModelStructure's outputs, derivatives and initial unknowns (rows of ``table``)."""
    outputs = [r for r in table.rows if r.kind == "output"]
    derivs = [table.derivative_variable(i) for i in range(len(block.states))]
    if not codegen.model_exchange(block):
        return outputs, derivs, outputs
    initial = sorted({r.vr: r for r in outputs + derivs +
                      [table.state_variable(i) for i in range(len(block.states))]}.values(), key=lambda r: r.vr)
    return outputs, derivs, initial


def model_description(block, table: VariableTable, guid: str, deps: dict[int, list[int]],
                      stop_time: float = 6.28, step_size: float = 1e-3) -> str:
    """The complete modelDescription.xml text (deterministic: no timestamps)."""
    caps = (f'canGetAndSetFMUstate="true" canSerializeFMUstate="true" '
            f'providesDirectionalDerivative="{str(codegen.has_jvp(block)).lower()}" '
            f'canNotUseMemoryManagementFunctions="true"')
    sources = "      <SourceFiles>\n" + "\n".join(
        f'        <File name="{f}"/>' for f in SOURCE_FILES) + "\n      </SourceFiles>\n"
    parts = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(block.name)} guid="{guid}" '
             f'description={quoteattr(block.description)} version={quoteattr(block.version)} '
             f'generationTool="{GENERATION_TOOL}" variableNamingConvention="structured" '
             f'numberOfEventIndicators="0">']
    if codegen.model_exchange(block):
        parts.append(f'  <ModelExchange modelIdentifier="{block.name}" {caps}>\n{sources}  </ModelExchange>')
    parts.append(f'  <CoSimulation modelIdentifier="{block.name}" canHandleVariableCommunicationStepSize="true" '
                 f'{caps}>\n{sources}  </CoSimulation>')
    parts += _shared_sections(table, stop_time, step_size)
    parts.append("  <ModelVariables>")
    parts += [_scalar_variable(block, table, r) for r in table.rows]
    parts.append("  </ModelVariables>")
    outputs, derivs, initial = _structure(block, table)
    structure = ("  <ModelStructure>\n" + _unknowns("Outputs", outputs, deps)
                 + _unknowns("Derivatives", derivs, deps)
                 + _unknowns("InitialUnknowns", initial, {}) + "  </ModelStructure>")
    parts.append(structure)
    parts.append("</fmiModelDescription>\n")
    return "\n".join(parts)


# ---- FMI 3.0 ----------------------------------------------------------------------------------

#: FMI 3 type element of each variable type (every variable is a scalar: see fmu/c/fmi3Functions.c).
FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}


def time_value_reference(table: VariableTable) -> int:
    """The FMI 3 independent variable ``time``: the value reference after the table's last."""
    return len(table.rows)


def _variable3(block, table, r) -> str:
    attrs = _attributes(block, r)
    if r.start is not None and r.kind in ("parameter", "input"):
        attrs.append(f'start="{_num(r.start, r.type)}"')
    if r.type == "Real":
        attrs.append(f'unit={quoteattr(r.unit or "1")}')
        if r.derivative_of >= 0:
            attrs.append(f'derivative="{table.state_variable(r.derivative_of).vr}"')
    return f'    <{FMI3_TYPES[r.type]} {" ".join(attrs)}/>'


def _unknowns3(tag, items, deps) -> list[str]:
    rows = []
    for r in items:
        d = deps.get(r.vr)
        dep = "" if d is None else f' dependencies="{" ".join(str(v) for v in d)}"' if d else ' dependencies=""'
        rows.append(f'    <{tag} valueReference="{r.vr}"{dep}/>')
    return rows


def model_description_fmi3(block, table: VariableTable, token: str, deps: dict[int, list[int]],
                           stop_time: float = 6.28, step_size: float = 1e-3) -> str:
    """The FMI 3.0 modelDescription.xml text of the same variable table (value references and
    names as in FMI 2; ``time`` added as the independent variable)."""
    derivatives = str(codegen.has_jvp(block)).lower()
    caps = (f'canGetAndSetFMUState="true" canSerializeFMUState="true" '
            f'providesDirectionalDerivatives="{derivatives}" providesAdjointDerivatives="{derivatives}"')
    parts = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="3.0" modelName={quoteattr(block.name)} '
             f'instantiationToken="{token}" description={quoteattr(block.description)} '
             f'version={quoteattr(block.version)} generationTool="{GENERATION_TOOL}" '
             f'variableNamingConvention="structured">']
    if codegen.model_exchange(block):
        parts.append(f'  <ModelExchange modelIdentifier="{block.name}" {caps}/>')
    parts.append(f'  <CoSimulation modelIdentifier="{block.name}" canHandleVariableCommunicationStepSize="true" '
                 f'{caps} hasEventMode="{str(bool(block.discrete_states)).lower()}"/>')
    parts += _shared_sections(table, stop_time, step_size)
    parts.append("  <ModelVariables>")
    parts.append(f'    <Float64 name="time" valueReference="{time_value_reference(table)}" '
                 'description="simulation time" causality="independent" variability="continuous"/>')
    parts += [_variable3(block, table, r) for r in table.rows]
    parts.append("  </ModelVariables>")
    outputs, derivs, initial = _structure(block, table)
    parts.append("  <ModelStructure>")
    parts += _unknowns3("Output", outputs, deps)
    parts += _unknowns3("ContinuousStateDerivative", derivs, deps)
    parts += _unknowns3("InitialUnknown", initial, codegen.initial_dependencies(block, table))
    parts.append("  </ModelStructure>")
    parts.append("</fmiModelDescription>\n")
    return "\n".join(parts)


def build_description_fmi3(block) -> str:
    """``sources/buildDescription.xml``: FMI 3's list of the C sources (fmpy's ``build_platform_binary``
    rebuilds the binary from it)."""
    files = "\n".join(f'      <SourceFile name="{f}"/>' for f in ("fmi3Functions.c",) + SOURCE_FILES[1:])
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{block.name}">\n    <SourceFileSet language="C99">\n'
            f'{files}\n    </SourceFileSet>\n  </BuildConfiguration>\n</fmiBuildDescription>\n')
