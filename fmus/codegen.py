"""C sources for one model: CasADi-generated equations plus the configuration header of the wrapper.

The generic wrapper ``fmus/c/fmi2_wrapper.c`` knows nothing about a particular model. It calls three
C functions with fixed names (:data:`C_FUNCTIONS`) and reads the sizes and variable tables from
``model_config.h``. This module writes both from a :class:`kneecosim.fmus.spec.ModelSpec`:

- ``kc_model.c`` / ``kc_model.h``: ``casadi.CodeGenerator`` output for ``spec.init``, ``spec.step`` and
  ``spec.output`` renamed ``kc_init``, ``kc_step`` and ``kc_output`` (and ``spec.multistep`` as
  ``kc_multistep`` when the model has one), standalone (no CasADi at run time).
  Before generation every function is wrapped so that all its inputs and outputs are dense column
  vectors: the wrapper then reads and writes plain ``double`` arrays, whatever shape or sparsity the
  model chose (a structural zero in an output would otherwise simply not be written).
- ``model_config.h``: sizes, variable tables (name, causality, start, min, max; index = value
  reference), state names, internal step, the steps of one ``kc_multistep`` call
  (``KC_MULTISTEP_SUBSTEPS``, 0 without one), model name and GUID.

The GUID is a hash of everything the binary's behaviour depends on, so an FMU built from the same spec
has the same GUID and a changed model a new one.
"""

from __future__ import annotations

import math
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from kneecosim.fmus.spec import ModelSpec, Variable

CASADI_SOURCE = "kc_model.c"
CASADI_HEADER = "kc_model.h"
CONFIG_HEADER = "model_config.h"

C_FUNCTIONS: dict[str, str] = {"init": "kc_init", "step": "kc_step", "output": "kc_output",
                               "multistep": "kc_multistep"}
"""C name of each :class:`ModelSpec` function in the generated code (the wrapper calls these; ``multistep``
only when the spec has one)."""

_ARG_NAMES: dict[str, tuple[str, ...]] = {
    "init": ("p",),
    "step": ("x", "u", "p", "h"),
    "output": ("x", "u", "p"),
    "multistep": ("x", "u", "p", "h"),
}
_RES_NAMES: dict[str, tuple[str, ...]] = {
    "init": ("x0",), "step": ("x_next",), "output": ("y",), "multistep": ("x_next", "explicit"),
}

CODEGEN_OPTIONS: dict[str, object] = {
    "with_header": True,
    "casadi_real": "double",
    "casadi_int": "long long",
}

# Fixed namespace: GUIDs are uuid5 of the model's content, reproducible across machines and runs.
_GUID_NAMESPACE = uuid.UUID("6b1f3c52-1d8e-4f5a-9a57-3f0c2f5e7a10")

CAUSALITY_CODES: dict[str, int] = {"input": 0, "output": 1, "parameter": 2}


@dataclass(frozen=True)
class GeneratedSources:
    """The model-specific C files (name -> text) and the GUID they were generated for."""

    guid: str
    files: tuple[tuple[str, str], ...]

    def text(self, name: str) -> str:
        """Content of the generated file ``name`` (one of the keys of :attr:`files`)."""
        for fname, text in self.files:
            if fname == name:
                return text
        raise KeyError(f"no generated file {name!r}; have {[f for f, _ in self.files]}")


def dense_column_function(f: ca.Function, c_name: str, sizes: tuple[int, ...], role: str) -> ca.Function:
    """``f`` renamed ``c_name``, taking dense column inputs of lengths ``sizes`` and returning dense columns.

    An ``SXFunction`` stays SX (scalar code, fastest C); anything else is wrapped in MX so that
    constructs SX cannot express (linear solvers, nested calls) keep their structure.
    """
    sym = ca.SX.sym if f.is_a("SXFunction") else ca.MX.sym
    names = _ARG_NAMES[role]
    args = [sym(name, n, 1) for name, n in zip(names, sizes, strict=True)]
    shaped = [ca.reshape(a, f.size1_in(i), f.size2_in(i)) for i, a in enumerate(args)]
    outs = [ca.densify(ca.reshape(out, out.numel(), 1)) for out in f.call(shaped)]
    return ca.Function(c_name, args, outs, list(names), list(_RES_NAMES[role][: len(outs)]))


def casadi_sources(spec: ModelSpec) -> tuple[str, str]:
    """CasADi C code ``(kc_model.c, kc_model.h)`` for the three functions of ``spec``."""
    n, nu, npar = spec.n_states, len(spec.inputs), len(spec.parameters)
    sizes = {"init": (npar,), "step": (n, nu, npar, 1), "output": (n, nu, npar), "multistep": (n, nu, npar, 1)}
    cg = ca.CodeGenerator(CASADI_SOURCE, CODEGEN_OPTIONS)
    for role, c_name in C_FUNCTIONS.items():
        if getattr(spec, role) is not None:
            cg.add(dense_column_function(getattr(spec, role), c_name, sizes[role], role))
    with tempfile.TemporaryDirectory(prefix="kc_codegen_") as tmp:
        prefix = str(Path(tmp)) + "/"
        cg.generate(prefix)
        c_text = (Path(tmp) / CASADI_SOURCE).read_text()
        h_text = (Path(tmp) / CASADI_HEADER).read_text()
    return c_text, h_text


def _variable_signature(v: Variable) -> str:
    return repr((v.name, v.causality, v.unit, v.description, v.start, v.min, v.max))


def model_guid(spec: ModelSpec, casadi_c: str) -> str:
    """GUID ``{xxxxxxxx-...}`` derived from the spec's interface, its generated C code and its version."""
    parts = [
        spec.name,
        spec.description,
        repr(spec.internal_step),
        # Only when there is one: the GUID of a model without multistep stays what it was.
        *([f"multistep {spec.multistep_substeps}"] if spec.multistep_substeps else []),
        spec.version,
        *(_variable_signature(v) for v in spec.variables),
        *spec.state_names,
        casadi_c,
    ]
    return "{" + str(uuid.uuid5(_GUID_NAMESPACE, "\x1f".join(parts))) + "}"


def c_string(s: str) -> str:
    """``s`` as a C string literal; non-ASCII bytes (UTF-8) become octal escapes."""
    out = []
    for b in s.encode("utf-8"):
        ch = chr(b)
        if ch in ('"', "\\"):
            out.append("\\" + ch)
        elif 0x20 <= b < 0x7F and ch != "?":  # '?' escaped to rule out trigraphs
            out.append(ch)
        else:
            out.append(f"\\{b:03o}")
    return '"' + "".join(out) + '"'


def c_double(x: float) -> str:
    """``x`` as a C double literal that parses back to exactly the same value (``repr`` round-trips)."""
    if math.isnan(x):
        raise ValueError(f"c_double: NaN has no place in the model tables (got {x!r})")
    if math.isinf(x):
        return "INFINITY" if x > 0 else "(-INFINITY)"
    text = repr(float(x))
    return text if ("." in text or "e" in text or "inf" in text) else text + ".0"


def _bound(v: Variable, which: str) -> float:
    value = getattr(v, which)
    if value is None:
        return -math.inf if which == "min" else math.inf
    if math.isnan(value):
        raise ValueError(f"variable {v.name!r}: {which} is NaN; allowed: a number or None")
    return float(value)


def _c_array(ctype: str, name: str, items: list[str]) -> str:
    # C99 has no zero-length arrays: an empty table gets one unused slot (KC_DIM).
    body = ",\n    ".join(items) if items else "0"
    return f"static const {ctype} {name}[KC_DIM({len(items)})] = {{\n    {body}\n}};\n"


def config_header(spec: ModelSpec, guid: str) -> str:
    """Text of ``model_config.h``: sizes, variable tables in value-reference order, state names."""
    variables = spec.variables
    starts = [c_double(v.start if v.start is not None else 0.0) for v in variables]
    lines = [
        f"/* Generated by fmus/codegen.py from the ModelSpec {spec.name!r}. Do not edit. */",
        "#ifndef KC_MODEL_CONFIG_H",
        "#define KC_MODEL_CONFIG_H",
        "",
        "#include <math.h>",
        "",
        f"#define KC_MODEL_NAME {c_string(spec.name)}",
        f"#define KC_GUID {c_string(guid)}",
        f"#define KC_N_STATES {spec.n_states}",
        f"#define KC_N_INPUTS {len(spec.inputs)}",
        f"#define KC_N_OUTPUTS {len(spec.outputs)}",
        f"#define KC_N_PARAMETERS {len(spec.parameters)}",
        f"#define KC_N_VARIABLES {len(variables)}",
        f"#define KC_INTERNAL_STEP {c_double(spec.internal_step)}",
        "/* Internal steps of one kc_multistep call (0: the model has none, doStep runs kc_step only). */",
        f"#define KC_MULTISTEP_SUBSTEPS {spec.multistep_substeps}",
        "",
        "/* Causality codes of kc_variable_causality. */",
        *(f"#define KC_{name.upper()} {code}" for name, code in CAUSALITY_CODES.items()),
        "",
        "/* Size of a table of n entries: C99 forbids zero-length arrays. */",
        "#define KC_DIM(n) ((n) > 0 ? (n) : 1)",
        "",
        "/* Variable tables, indexed by value reference (inputs, then outputs, then parameters). */",
        _c_array("char *const", "kc_variable_names", [c_string(v.name) for v in variables]),
        _c_array("int", "kc_variable_causality", [f"KC_{v.causality.upper()}" for v in variables]),
        "/* Start values (0 for outputs, which have none). */",
        _c_array("double", "kc_variable_start", starts),
        _c_array("double", "kc_variable_min", [c_double(_bound(v, "min")) for v in variables]),
        _c_array("double", "kc_variable_max", [c_double(_bound(v, "max")) for v in variables]),
        _c_array("char *const", "kc_state_names", [c_string(s) for s in spec.state_names]),
        "#endif /* KC_MODEL_CONFIG_H */",
        "",
    ]
    return "\n".join(lines)


def generate_sources(spec: ModelSpec) -> GeneratedSources:
    """All model-specific C files of ``spec`` and its GUID."""
    for v in spec.variables:  # fail here, with the variable's name, rather than in the C compiler
        _bound(v, "min")
        _bound(v, "max")
    c_text, h_text = casadi_sources(spec)
    guid = model_guid(spec, c_text)
    files = (
        (CASADI_SOURCE, c_text),
        (CASADI_HEADER, h_text),
        (CONFIG_HEADER, config_header(spec, guid)),
    )
    return GeneratedSources(guid=guid, files=files)
