"""Python functions generated from sim.mmg's term table, rewritten as C (for ident.fmu).

ident.ekf generates the model's forces and derivative with the coefficients as an argument
(``forces_source``: ``fth(psi, u, v, r, c, w, th) -> (X, Y, N)``; ``param_deriv_source``:
``f(u, v, r, psi, c, w, th) -> (u', v', r', psi', x', y')``).  That code is straight-line
arithmetic: tuple unpacks of its sequence arguments, assignments of expressions built from
+ - * / **, comparisons used as 0/1, and calls of abs, cos, sin, atan2, exp, log, sqrt; it
ends in a tuple return.  ``to_c`` parses it with ``ast`` and writes the same statements in C,
every operation parenthesised as Python evaluates it (left to right, same precedence), numbers
written so that C reads back the same double (``repr``), ``x**p`` as ``pow(x, p)`` as CPython
computes it.  Sequence arguments become ``const double *``; the returned tuple is written to
``out``; a call of another translated function unpacked into names uses a local array.
"""
from __future__ import annotations

import ast

_FUNCS = {"abs": "fabs", "cos": "cos", "sin": "sin", "atan2": "atan2", "exp": "exp", "log": "log",
          "sqrt": "sqrt", "sgn": "acv_sgn"}
_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
_CMPOPS = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!="}


class TranslationError(ValueError):
    """The generated Python uses a construct this translator does not know (a generator change)."""


def _num(v) -> str:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TranslationError(f"constant {v!r} is not a number")
    s = repr(float(v))
    if s in ("inf", "-inf", "nan"):
        raise TranslationError(f"constant {v!r} is not finite")
    return s


def expr(node: ast.AST) -> str:
    """C text of one Python expression."""
    if isinstance(node, ast.Constant):
        return _num(node.value)
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.BinOp):
        a, b = expr(node.left), expr(node.right)
        if isinstance(node.op, ast.Pow):
            return f"pow({a}, {b})"
        if type(node.op) not in _BINOPS:
            raise TranslationError(f"operator {type(node.op).__name__} at line {node.lineno}")
        return f"({a} {_BINOPS[type(node.op)]} {b})"
    if isinstance(node, ast.UnaryOp):
        if isinstance(node.op, ast.USub):
            return f"(-{expr(node.operand)})"
        if isinstance(node.op, ast.UAdd):
            return expr(node.operand)
    if isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in _CMPOPS:
        return f"((double)({expr(node.left)} {_CMPOPS[type(node.ops[0])]} {expr(node.comparators[0])}))"
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FUNCS and not node.keywords:
        return f"{_FUNCS[node.func.id]}({', '.join(expr(a) for a in node.args)})"
    raise TranslationError(f"cannot translate {ast.dump(node)[:80]} (line {getattr(node, 'lineno', '?')})")


def _names(target) -> list[str]:
    if isinstance(target, ast.Name):
        return [target.id]
    if isinstance(target, ast.Tuple) and all(isinstance(e, ast.Name) for e in target.elts):
        return [e.id for e in target.elts]
    raise TranslationError(f"assignment target {ast.dump(target)[:60]}")


def function(src: str, name: str, c_name: str | None = None, callees: dict | None = None,
             seq_args: tuple = ()) -> tuple[str, int]:
    """C text of the Python function ``name`` in ``src`` and the length of the tuple it returns.

    ``callees``: {python name: (C name, length of its returned tuple)} of translated functions it
    may call; ``seq_args``: arguments that are sequences besides those it unpacks.  The C function is ``static void c_name(double a, ..., const double *seq, ...,
    double *out)``."""
    callees = callees or {}
    mod = ast.parse(src)
    fn = next((n for n in mod.body if isinstance(n, ast.FunctionDef) and n.name == name), None)
    if fn is None:
        raise TranslationError(f"no function {name!r} in the generated source")
    args = [a.arg for a in fn.args.args]
    seqs = set(seq_args) | {s.value.id for s in fn.body if isinstance(s, ast.Assign) and isinstance(s.targets[0], ast.Tuple)
            and isinstance(s.value, ast.Name) and s.value.id in args}
    lines, declared, n_out, tmp = [], set(args), None, 0
    for s in fn.body:
        if isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant):      # a docstring
            continue
        if isinstance(s, ast.Assign) and len(s.targets) == 1:
            names, v = _names(s.targets[0]), s.value
            if isinstance(v, ast.Name) and v.id in seqs:                      # a, b, c = seq
                rhs = [f"{v.id}[{i}]" for i in range(len(names))]
            elif isinstance(v, ast.Call) and isinstance(v.func, ast.Name) and v.func.id in callees:
                cname, n = callees[v.func.id]
                if n != len(names):
                    raise TranslationError(f"{v.func.id} returns {n} values, {len(names)} names at line {s.lineno}")
                lines.append(f"    double _t{tmp}[{n}];")
                lines.append(f"    {cname}({', '.join(a.id if isinstance(a, ast.Name) else expr(a) for a in v.args)}, "
                             f"_t{tmp});")
                rhs = [f"_t{tmp}[{i}]" for i in range(n)]
                tmp += 1
            elif len(names) == 1:
                rhs = [expr(v)]
            else:
                raise TranslationError(f"tuple assignment at line {s.lineno}")
            for n_, r in zip(names, rhs):
                if n_ in declared:
                    raise TranslationError(f"{n_!r} assigned twice (line {s.lineno})")
                declared.add(n_)
                lines.append(f"    const double {n_} = {r};")
            continue
        if isinstance(s, ast.Return) and isinstance(s.value, ast.Tuple):
            n_out = len(s.value.elts)
            lines += [f"    out[{i}] = {expr(e)};" for i, e in enumerate(s.value.elts)]
            continue
        raise TranslationError(f"statement {type(s).__name__} at line {s.lineno}")
    if n_out is None:
        raise TranslationError(f"{name} returns no tuple")
    params = [f"const double *{a}" if a in seqs else f"double {a}" for a in args]
    head = f"static void {c_name or name}({', '.join(params + ['double *out'])})"
    return head + "\n{\n" + "\n".join(lines) + "\n}\n", n_out
