"""One expression graph for all the functions an FMU calls, rebuilt node by node.

CasADi gives each of a block's functions (derivatives, outputs, update, ...)
its own expression graph, so the C code of two functions, or of the four
stages of an RK4 step built from one function, computes their common parts
once each. :class:`Graph` re-evaluates the functions' SX algorithms,
instruction by instruction, on shared nodes:

- a node is identified by its operation and operands (``a + b`` and ``b + a``
  alike), so a subexpression common to several functions or RK4 stages is
  one node, computed once by the code generated from it;
- every node knows whether it depends on the parameters only, so the
  parameter-only parts (a mass matrix's constant terms, a path's start
  angle) can be *hoisted*: computed once per parameter change into derived
  values ``w = derived(p)`` (:meth:`Graph.functions`).

Nodes are rebuilt with CasADi's on-the-fly simplification off, so each keeps
the operation and operands it had in the block's function; a merged node is
one whose operands are the same nodes, so it holds the same value. Every
value the generated code computes is therefore bit for bit the value the
block's own functions compute, however the work is shared or hoisted.
"""
from __future__ import annotations

import contextlib
import struct

import casadi as ca

#: Operations whose operands may be swapped without changing a bit of the result (IEEE 754).
_COMMUTATIVE = frozenset({ca.OP_ADD, ca.OP_MUL})
#: Operations that are not arithmetic on scalars (calls of other functions and the like).
_UNSUPPORTED = frozenset(getattr(ca, n) for n in ("OP_CALL", "OP_ASSERTION", "OP_PRINTME", "OP_MONITOR")
                         if hasattr(ca, n))


@contextlib.contextmanager
def _as_written():
    """CasADi's on-the-fly simplification off (``x - x`` stays a subtraction)."""
    before = ca.GlobalOptions.getSimplificationOnTheFly()
    ca.GlobalOptions.setSimplificationOnTheFly(False)
    try:
        yield
    finally:
        ca.GlobalOptions.setSimplificationOnTheFly(before)


class Graph:
    """Shared nodes of a block's functions (see the module docstring).

    Nodes are integers; :meth:`vector` makes input symbols, :meth:`call`
    applies a CasADi function to nodes, :meth:`op` builds one operation, and
    :meth:`functions` turns chosen outputs into CasADi functions.
    """

    def __init__(self):
        self._key: dict = {}
        self._nodes: list = []        # (op, a, b) for operations, ("const", value) or ("sym", name, i)
        self._param: list[bool] = []  # depends on parameters (and constants) only
        self._names: dict[str, list[int]] = {}

    # ---------------------------------------------------------------- building
    def _add(self, key, node, param: bool) -> int:
        found = self._key.get(key)
        if found is not None:
            return found
        self._key[key] = len(self._nodes)
        self._nodes.append(node)
        self._param.append(param)
        return len(self._nodes) - 1

    def vector(self, name: str, n: int, parameter: bool = False) -> list[int]:
        """``n`` input symbols ``name[0..n-1]``; parameters are what :meth:`functions` may hoist."""
        if name in self._names:
            raise ValueError(f"graph: input {name!r} made twice")
        ids = [self._add(("sym", name, i), ("sym", name, i), parameter) for i in range(n)]
        self._names[name] = ids
        return ids

    def const(self, value: float) -> int:
        value = float(value)
        return self._add(("const", struct.pack("<d", value)), ("const", value), True)

    def op(self, op: int, a: int, b: int | None = None) -> int:
        """The node ``op(a)`` or ``op(a, b)``."""
        if b is None:
            return self._add((op, a), (op, a, None), self._param[a])
        key = (op, min(a, b), max(a, b)) if op in _COMMUTATIVE else (op, a, b)
        return self._add(key, (op, a, b), self._param[a] and self._param[b])

    def call(self, f: ca.Function, args: list[list[int]]) -> list[list[int]]:
        """Apply ``f`` (SX, or MX that expands) to node vectors: one dense node vector per output."""
        f = f.expand() if f.is_a("MXFunction") else f
        if len(args) != f.n_in():
            raise ValueError(f"graph: {f.name()} takes {f.n_in()} inputs, got {len(args)}")
        for i, a in enumerate(args):
            if len(a) != f.nnz_in(i) or not f.sparsity_in(i).is_dense():
                raise ValueError(f"graph: input {f.name_in(i)} of {f.name()} must be dense with {len(a)} entries")
        work: dict[int, int] = {}
        outs = []
        for i in range(f.n_out()):
            sp = f.sparsity_out(i)
            outs.append([None] * (sp.size1() * sp.size2()))
        dense = [f.sparsity_out(i).find() for i in range(f.n_out())]   # nonzero -> dense position
        for k in range(f.n_instructions()):
            op = f.instruction_id(k)
            ins, out = f.instruction_input(k), f.instruction_output(k)
            if op == ca.OP_INPUT:
                work[out[0]] = args[ins[0]][ins[1]]
            elif op == ca.OP_OUTPUT:
                outs[out[0]][dense[out[0]][out[1]]] = work[ins[0]]
            elif op == ca.OP_CONST:
                work[out[0]] = self.const(f.instruction_constant(k))
            elif op in _UNSUPPORTED or len(ins) not in (1, 2):
                raise ValueError(f"graph: {f.name()} uses operation {op}, which the code generator does not "
                                 "rebuild; write the block with elementary operations")
            else:
                work[out[0]] = self.op(op, *[work[j] for j in ins])
        zero = self.const(0.0)
        return [[zero if n is None else n for n in o] for o in outs]

    # ---------------------------------------------------------------- output
    def _reachable(self, roots, stop) -> list[int]:
        seen, stack = set(), [r for r in roots if r not in stop]
        while stack:
            n = stack.pop()
            if n in seen:
                continue
            seen.add(n)
            node = self._nodes[n]
            if not isinstance(node[0], str):
                stack += [d for d in node[1:] if d is not None and d not in stop and d not in seen]
        return sorted(seen)

    def _trivial(self, n: int) -> bool:
        return isinstance(self._nodes[n][0], str)

    def hoisted(self, roots: list[int]) -> list[int]:
        """Parameter-only operations that nodes depending on more than the parameters use (or that are
        roots themselves): what ``derived(p)`` computes."""
        out = set()
        for n in self._reachable(roots, set()):
            node = self._nodes[n]
            if isinstance(node[0], str) or self._param[n]:
                continue
            out.update(d for d in node[1:] if d is not None and self._param[d] and not self._trivial(d))
        out.update(r for r in roots if self._param[r] and not self._trivial(r))
        return sorted(out)

    def _sx(self, roots, symbols: dict[str, ca.SX], replace: dict[int, ca.SX]) -> dict[int, ca.SX]:
        """SX of every node needed for ``roots``; nodes in ``replace`` become the given SX."""
        value = dict(replace)
        with _as_written():
            for n in self._reachable(roots, replace):
                node = self._nodes[n]
                if node[0] == "sym":
                    value[n] = symbols[node[1]][node[2]]
                elif node[0] == "const":
                    value[n] = ca.SX(node[1])
                elif node[2] is None:
                    value[n] = ca.SX.unary(node[0], value[node[1]])
                else:
                    value[n] = ca.SX.binary(node[0], value[node[1]], value[node[2]])
        return value

    def functions(self, specs, parameters: str = "p", derived_name: str = "derived",
                  hoist: bool = True) -> tuple[list[ca.Function], int]:
        """CasADi functions of chosen nodes, with parameter-only work hoisted.

        Parameters
        ----------
        specs : list of (name, inputs, outputs, replace)
            ``inputs``: input names (vectors made by :meth:`vector`, in the
            function's argument order, the derived values ``"w"`` among them
            where the function is to receive them); ``outputs``: (name, node
            list) pairs; ``replace``: node -> (input name, index), nodes whose
            value the caller passes in (e.g. an RK4 stage it has already).
        parameters : str
            Name of the parameter vector.
        derived_name : str
            Name of the function computing the hoisted values ``w`` from the parameters.
        hoist : bool
            Hoist at all (False: ``derived`` is empty).

        Returns
        -------
        (functions, n_w)
            ``derived`` first (``(p) -> w``), then one function per spec.
        """
        roots = [n for _, _, outs, _ in specs for _, nodes in outs for n in nodes]
        lifted = self.hoisted(roots) if hoist else []
        w = ca.SX.sym("w", len(lifted))
        symbols = {name: ca.SX.sym(name, len(ids)) for name, ids in self._names.items()}
        symbols["w"] = w
        p_values = self._sx(lifted, symbols, {})
        derived = ca.Function(derived_name, [symbols[parameters]], [ca.vertcat(*[p_values[n] for n in lifted])
                                                                       if lifted else ca.SX(0, 1)],
                              [parameters], ["w"])
        by_w = {n: w[i] for i, n in enumerate(lifted)}
        out = [derived]
        for name, inputs, outputs, replace in specs:
            sub = dict(by_w) if "w" in inputs else {}
            sub.update({n: symbols[v][i] for n, (v, i) in (replace or {}).items()
                        if not self._trivial(n)})
            nodes = [n for _, ns in outputs for n in ns]
            values = self._sx(nodes, symbols, sub)
            exprs = [ca.vertcat(*[values[n] for n in ns]) if ns else ca.SX(0, 1) for _, ns in outputs]
            out.append(ca.Function(name, [symbols[i] for i in inputs], exprs, list(inputs),
                                   [o for o, _ in outputs]))
        return out, len(lifted)

    def depends(self, nodes: list[int], name: str) -> list[bool]:
        """For each node: does it depend (structurally) on input vector ``name``?"""
        ids = set(self._names[name])
        memo: dict[int, bool] = {}
        for n in self._reachable(nodes, set()):      # ascending: operands before their users
            node = self._nodes[n]
            if node[0] == "sym":
                memo[n] = n in ids
            elif node[0] == "const":
                memo[n] = False
            else:
                memo[n] = any(memo[d] for d in node[1:] if d is not None)
        return [memo[n] for n in nodes]
