"""C code of an SX function that evaluates it for several intervals at once (SIMD across intervals).

CasADi's generated code of an SX function is straight-line scalar code: one call per interval, the
compiler cannot vectorise across calls. `simd_source(f, ...)` emits the same instructions on GCC/Clang
vector types of `PMPC_SIMD_WIDTH` doubles, lane l holding interval k0 + l: every addition, multiplication and
division of `PMPC_SIMD_WIDTH` intervals is one vector instruction. The width is the C compiler's
choice, by the instruction set it targets: 8 (`WIDE`, one AVX-512 register) where it defines
`__AVX512F__`, else 4 (`NARROW`, one AVX2 register); `-DPMPC_SIMD_WIDTH=4` or `=8` sets it. On a
CPU with AVX2 and no AVX-512 (AMD family 25) 8 lanes, two registers each, took the arm's
linearisation at N = 1750 1.2-1.3 times as long as 4 (BENCHMARKS.md, "Four lanes without
AVX-512"), with the same numbers to the bit. The functions without a vector form (sin,
cos, ...) are applied lane by lane with the C library's scalar function, so each lane computes what
the scalar code computes; only the compiler's fusing of multiplications and additions into
multiply-adds may differ, which moves the last bit of some entries (the tests compare with the
scalar code to 1e-13 relative).

The emitted functions, for strides given when emitting (compile-time constants),

    static void <name>(const double *const *arg, double *const *res)             PMPC_SIMD_WIDTH intervals
    static void <name>_tail(const double *const *arg, double *const *res, int lanes)   fewer
    static void <name>_lanes(const double *const *arg, double *const *res, int lanes)  either

read entry j of input i for lane l at `arg[i][l * arg_strides[i] + j]` and write entry j of output
i to `res[i][l * res_strides[i] + j]`, for lanes 0 .. lanes - 1 (1 <= lanes <= PMPC_SIMD_WIDTH; in the tail the
lanes beyond compute lane 0's values and are not written). Every input and output must be dense and
given. They are emitted inside `#if defined(__GNUC__)`, which defines `<NAME>_SIMD` there, so a driver
can fall back on the scalar code where the compiler has no vector extension; a function with an
instruction outside `supported()` gets no SIMD code at all (`simd_source` returns "").
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

__all__ = ["WIDE", "NARROW", "native_width", "simd_source", "supported"]

WIDE = 8  # doubles per vector where the compiler targets AVX-512: one register
NARROW = 4  # elsewhere: one AVX2 register (8 lanes were two, and slower)


def native_width() -> int:
    """The lanes of code built for this machine's CPU (`-march=native`, the default flags): `WIDE`
    where it has AVX-512, else `NARROW`."""
    from ._codegen import cpu_details

    return WIDE if cpu_details()["vector"] == "avx512f" else NARROW

_BINARY = {ca.OP_ADD: "({a}+{b})", ca.OP_SUB: "({a}-{b})", ca.OP_MUL: "({a}*{b})", ca.OP_DIV: "({a}/{b})"}
# written as CasADi's code generator writes them (casadi_sq(x) = x*x, twice = 2.*x, inv = 1./x)
_UNARY = {ca.OP_ASSIGN: "{a}", ca.OP_NEG: "(-{a})", ca.OP_TWICE: "(2.*{a})", ca.OP_SQ: "({a}*{a})", ca.OP_INV: "(1./{a})"}
# lane by lane, with the C library's scalar functions and C's operators: (helper name, arity, scalar C)
_LANEWISE = {
    **{op: (name, 1, f"{name}(a)") for op, name in (
        (ca.OP_SIN, "sin"), (ca.OP_COS, "cos"), (ca.OP_TAN, "tan"), (ca.OP_SQRT, "sqrt"), (ca.OP_FABS, "fabs"),
        (ca.OP_EXP, "exp"), (ca.OP_LOG, "log"), (ca.OP_TANH, "tanh"), (ca.OP_SINH, "sinh"), (ca.OP_COSH, "cosh"),
        (ca.OP_ATAN, "atan"), (ca.OP_ASIN, "asin"), (ca.OP_ACOS, "acos"), (ca.OP_EXPM1, "expm1"), (ca.OP_LOG1P, "log1p"),
        (ca.OP_ERF, "erf"), (ca.OP_FLOOR, "floor"), (ca.OP_CEIL, "ceil"))},
    **{op: (name, 2, f"{name}(a, b)") for op, name in (
        (ca.OP_FMAX, "fmax"), (ca.OP_FMIN, "fmin"), (ca.OP_ATAN2, "atan2"), (ca.OP_POW, "pow"), (ca.OP_CONSTPOW, "pow"),
        (ca.OP_HYPOT, "hypot"), (ca.OP_FMOD, "fmod"), (ca.OP_COPYSIGN, "copysign"))},
    ca.OP_SIGN: ("sign", 1, "(a < 0 ? -1.0 : a > 0 ? 1.0 : a)"),
    ca.OP_NOT: ("not", 1, "(double)(!a)"),
    ca.OP_LT: ("lt", 2, "(double)(a < b)"),
    ca.OP_LE: ("le", 2, "(double)(a <= b)"),
    ca.OP_EQ: ("eq", 2, "(double)(a == b)"),
    ca.OP_NE: ("ne", 2, "(double)(a != b)"),
    ca.OP_AND: ("and", 2, "(double)(a && b)"),
    ca.OP_OR: ("or", 2, "(double)(a || b)"),
    ca.OP_IF_ELSE_ZERO: ("if_else_zero", 2, "(a ? b : 0.0)"),
}
_FLOW = {ca.OP_CONST, ca.OP_INPUT, ca.OP_OUTPUT}


def supported(f: ca.Function) -> bool:
    """Whether every instruction of `f` (an SX function with dense inputs and outputs) has a SIMD form."""
    if not f.is_a("SXFunction"):
        return False
    dense = all(f.sparsity_in(i).is_dense() for i in range(f.n_in())) and all(f.sparsity_out(i).is_dense() for i in range(f.n_out()))
    known = set(_BINARY) | set(_UNARY) | set(_LANEWISE) | _FLOW
    return dense and f.sz_w() > 0 and all(f.instruction_id(k) in known for k in range(f.n_instructions()))


def _helpers() -> str:
    lines = [
        "#ifndef PMPC_SIMD_WIDTH",
        "#if defined(__AVX512F__)",
        f"#define PMPC_SIMD_WIDTH {WIDE}",
        "#else",
        f"#define PMPC_SIMD_WIDTH {NARROW}",
        "#endif",
        "#endif",
        "typedef double pmpc_vd __attribute__((vector_size(8 * PMPC_SIMD_WIDTH)));",
        # a vector of lane l = p[l * stride] (stride a constant), and of c in every lane
    ]
    for i, width in enumerate((WIDE, NARROW)):
        lines += [
            f"#{'if' if i == 0 else 'elif'} PMPC_SIMD_WIDTH == {width}",
            "#define PMPC_V_LOAD(p, S) ((pmpc_vd){" + ", ".join(f"(p)[{l} * (S)]" for l in range(width)) + "})",
            "#define PMPC_V_SET(c) ((pmpc_vd){" + ", ".join("(c)" for _ in range(width)) + "})",
        ]
    lines += [
        "#else",
        f'#error "PMPC_SIMD_WIDTH must be {WIDE} or {NARROW}"',
        "#endif",
        "#if defined(__GLIBC__)",
        "void sincos(double x, double *s, double *c); /* glibc: the values of sin and cos, one range reduction */",
        "#define PMPC_SINCOS(x, s, c) sincos((x), (s), (c))",
        "#else",
        "#define PMPC_SINCOS(x, s, c) (*(s) = sin(x), *(c) = cos(x))",
        "#endif",
        "static inline void pmpc_v_sincos(pmpc_vd a, pmpc_vd *s, pmpc_vd *c)",
        "{",
        "    for (int l = 0; l < PMPC_SIMD_WIDTH; ++l) {",
        "        double sl, cl;",
        "        PMPC_SINCOS(a[l], &sl, &cl);",
        "        (*s)[l] = sl;",
        "        (*c)[l] = cl;",
        "    }",
        "}",
    ]
    for name, arity, scalar in sorted(set(_LANEWISE.values())):
        params, args = ("pmpc_vd va", "a = va[l]") if arity == 1 else ("pmpc_vd va, pmpc_vd vb", "a = va[l], b = vb[l]")
        lines.append(f"static inline pmpc_vd pmpc_v_{name}({params}) {{ pmpc_vd r; for (int l = 0; l < PMPC_SIMD_WIDTH; ++l) "
                     f"{{ const double {args}; r[l] = {scalar}; }} return r; }}")
    return "\n".join(lines)


def _sincos_pairs(f: ca.Function) -> dict[int, int]:
    """{k: j}: instruction k (a sin or a cos) and a later j (the other) of the same work entry, which
    no instruction between them writes, so that one sincos call gives both."""
    pairs, open_ = {}, {}  # open_: work entry -> (instruction, op) of an unpaired sin or cos reading it
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        if op in (ca.OP_SIN, ca.OP_COS):
            a = f.instruction_input(k)[0]
            first = open_.get(a)
            if first is not None and first[1] != op:
                pairs[first[0]] = k
                del open_[a]
            elif first is None:
                open_[a] = (k, op)
        if op != ca.OP_OUTPUT:  # this instruction writes its work entry: reads after it see another value
            open_.pop(f.instruction_output(k)[0], None)
    return pairs


def _tail(name: str, f: ca.Function, arg_strides: list[int], res_strides: list[int]) -> list[str]:
    """`<name>_tail(arg, res, lanes)`: the inputs of `lanes` intervals copied into a block of
    PMPC_SIMD_WIDTH (the lanes beyond repeat lane 0), one evaluation into a scratch block, its first
    lanes copied out; and `<name>_lanes`, which calls `<name>` for a whole block and the tail for fewer."""
    def size(stride, nnz):
        return f"(PMPC_SIMD_WIDTH - 1) * {stride} + {nnz}"
    ins = [(i, arg_strides[i], f.nnz_in(i)) for i in range(f.n_in())]
    outs = [(i, res_strides[i], f.nnz_out(i)) for i in range(f.n_out())]
    lines = [
        f"static void {name}_tail(const double *const *arg, double *const *res, int lanes)",
        "{",
        "    " + " ".join(f"double in{i}[{size(st, n)}];" for i, st, n in ins),
        "    " + " ".join(f"double out{i}[{size(st, n)}];" for i, st, n in outs),
        f"    const double *parg[{f.n_in()}] = {{" + ", ".join(f"in{i}" for i, _, _ in ins) + "};",
        f"    double *pres[{f.n_out()}] = {{" + ", ".join(f"out{i}" for i, _, _ in outs) + "};",
        "    for (int l = 0; l < PMPC_SIMD_WIDTH; ++l) {",
        "        const int from = l < lanes ? l : 0;",
    ]
    lines += [f"        for (int j = 0; j < {n}; ++j) in{i}[l * {st} + j] = arg[{i}][from * {st} + j];" for i, st, n in ins]
    lines += [
        "    }",
        f"    {name}(parg, pres);",
        "    for (int l = 0; l < lanes; ++l) {",
    ]
    lines += [f"        for (int j = 0; j < {n}; ++j) res[{i}][l * {st} + j] = out{i}[l * {st} + j];" for i, st, n in outs]
    lines += ["    }", "}"]
    lines += [f"static void {name}_lanes(const double *const *arg, double *const *res, int lanes)",
              f"{{ if (lanes == PMPC_SIMD_WIDTH) {name}(arg, res); else {name}_tail(arg, res, lanes); }}"]
    return lines


def _c_double(value: float) -> str:
    """A C expression of the double `value`, exactly (hexadecimal; infinities and NaN by name)."""
    value = float(value)
    if value != value:
        return "NAN"
    if value in (float("inf"), float("-inf")):
        return "INFINITY" if value > 0 else "(-INFINITY)"
    return f"({value.hex()})"


def simd_source(f: ca.Function, arg_strides: Sequence[int], res_strides: Sequence[int], name: str | None = None) -> str:
    """The C source of `f` evaluated for PMPC_SIMD_WIDTH intervals at once (see the module's docstring), with
    lane l's input i at `l * arg_strides[i]` from its pointer and output i at `l * res_strides[i]`,
    or "" if `supported(f)` is false. `name` defaults to `pmpc_simd_<f's name>`."""
    if not supported(f):
        return ""
    arg_strides, res_strides = [int(v) for v in arg_strides], [int(v) for v in res_strides]
    if len(arg_strides) != f.n_in() or len(res_strides) != f.n_out() or min(arg_strides + res_strides) < 1:
        raise ValueError(f"simd_source({f.name()!r}): give a positive stride for each of its {f.n_in()} inputs and "
                         f"{f.n_out()} outputs; got {arg_strides} and {res_strides}")
    sizes = [f.nnz_in(i) for i in range(f.n_in())] + [f.nnz_out(i) for i in range(f.n_out())]
    if any(st < n for st, n in zip(arg_strides + res_strides, sizes)):
        raise ValueError(f"simd_source({f.name()!r}): the strides {arg_strides} and {res_strides} are shorter than the "
                         f"inputs' and outputs' sizes {sizes}; one interval's entries must not overlap the next's")
    name = name or f"pmpc_simd_{f.name()}"
    body = []
    offsets = [sum(f.nnz_out(j) for j in range(i)) for i in range(f.n_out())]  # of each output in `out`
    pairs, partner_of = _sincos_pairs(f), {}
    temps = []
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i_in, i_out = f.instruction_input(k), f.instruction_output(k)
        if k in partner_of:  # the second of a sin/cos pair: computed with the first
            body.append(f"    w{i_out[0]} = {partner_of[k]};")
            continue
        if k in pairs:
            j = pairs[k]
            s, c = f"ps{k}", f"pc{k}"
            temps += [s, c]
            body.append(f"    pmpc_v_sincos(w{i_in[0]}, &{s}, &{c});")
            body.append(f"    w{i_out[0]} = {s if op == ca.OP_SIN else c};")
            partner_of[j] = c if op == ca.OP_SIN else s
            continue
        if op == ca.OP_OUTPUT:
            body.append(f"    out[{offsets[i_out[0]] + i_out[1]}] = w{i_in[0]};")
            continue
        target = f"w{i_out[0]}"
        if op == ca.OP_CONST:
            expr = f"PMPC_V_SET({_c_double(f.instruction_constant(k))})"
        elif op == ca.OP_INPUT:
            expr = f"PMPC_V_LOAD(a{i_in[0]} + {i_in[1]}, {arg_strides[i_in[0]]})"
        elif op in _BINARY:
            expr = _BINARY[op].format(a=f"w{i_in[0]}", b=f"w{i_in[1]}")
        elif op in _UNARY:
            expr = _UNARY[op].format(a=f"w{i_in[0]}")
        else:
            helper, arity, _ = _LANEWISE[op]
            expr = f"pmpc_v_{helper}(" + ", ".join(f"w{i}" for i in i_in[:arity]) + ")"
        body.append(f"    {target} = {expr};")
    decls = ", ".join([f"w{i}" for i in range(f.sz_w())] + temps)
    guard = f"{name.upper()}_SIMD"
    return "\n".join([
        f"/* {f.name()} for PMPC_SIMD_WIDTH intervals at once (generated by passivempc._simd) */",
        "#if defined(__GNUC__)",
        "#include <math.h>",
        "#ifndef PMPC_SIMD_HELPERS /* once per translation unit */",
        "#define PMPC_SIMD_HELPERS 1",
        _helpers(),
        "#endif",
        f"#define {guard} 1",
        f"static void {name}(const double *const *arg, double *const *res)",
        "{",
        *[f"    const double *restrict a{i} = arg[{i}];" for i in range(f.n_in())],
        f"    pmpc_vd {decls};",
        f"    pmpc_vd out[{f.nnz_out()}]; /* the outputs, written out lane by lane at the end */",
        *body,
        "    for (int l = 0; l < PMPC_SIMD_WIDTH; ++l) {",
        *[f"        for (int j = 0; j < {f.nnz_out(i)}; ++j) res[{i}][l * {res_strides[i]} + j] = out[{offsets[i]} + j][l];"
          for i in range(f.n_out())],
        "    }",
        "}",
        *_tail(name, f, arg_strides, res_strides),
        "#endif",
        "",
    ])
