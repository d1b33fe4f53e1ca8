"""Vectorised evaluation of a CasADi SX function over many points with numpy.

CasADi's own ``Function.map`` interprets the instruction list once per point, plus DM
conversions; for the projection's tens of thousands of stencils an iteration that was several
times slower in scratch timings. Here the instruction list is walked once and every instruction
is one numpy operation on arrays of all points: the expression, its CSE and its derivatives are
still CasADi's, only the loop is turned inside out.

Shapes: a function with inputs of ``n_i`` nonzeros each takes ``(n_i, P)`` arrays (P points) and
returns a list of ``(n_o, P)`` arrays. Floating-point warnings are silenced: a point where the
expression is undefined (0/0) comes back as NaN, for the caller to handle.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

_BINARY: dict[int, Callable[[Any, Any], Any]] = {}
_UNARY: dict[int, Callable[[Any], Any]] = {}


def _tables() -> None:
    import casadi as ca

    _BINARY.update(
        {
            ca.OP_ADD: np.add,
            ca.OP_SUB: np.subtract,
            ca.OP_MUL: np.multiply,
            ca.OP_DIV: np.divide,
            ca.OP_POW: np.power,
            ca.OP_CONSTPOW: np.power,
            ca.OP_ATAN2: np.arctan2,
            ca.OP_FMIN: np.minimum,
            ca.OP_FMAX: np.maximum,
            ca.OP_HYPOT: np.hypot,
        }
    )
    _UNARY.update(
        {
            ca.OP_NEG: np.negative,
            ca.OP_SQRT: np.sqrt,
            ca.OP_SQ: np.square,
            ca.OP_TWICE: lambda a, out=None: np.add(a, a, out=out),
            ca.OP_INV: np.reciprocal,
            ca.OP_FABS: np.abs,
            ca.OP_EXP: np.exp,
            ca.OP_LOG: np.log,
            ca.OP_SIN: np.sin,
            ca.OP_COS: np.cos,
            ca.OP_TAN: np.tan,
            ca.OP_ATAN: np.arctan,
            ca.OP_TANH: np.tanh,
            ca.OP_ASSIGN: lambda a, out=None: np.copyto(out, a) or out if out is not None else a,
        }
    )


class VectorisedSX:
    """``VectorisedSX(f)(*inputs)`` evaluates the SX function ``f`` at P points at once.

    Args:
        f: a ``casadi.Function`` built from SX expressions (dense inputs and outputs).

    Raises:
        ValueError: the function uses an operation this evaluator does not know (the message
            names it), or is not an SX function.
    """

    def __init__(self, f: Any) -> None:
        import casadi as ca

        if not _BINARY:
            _tables()
        if not f.is_a("SXFunction"):
            raise ValueError(f"VectorisedSX needs an SX function, got {f.class_name()}")
        self.n_in = [f.nnz_in(i) for i in range(f.n_in())]
        self.n_out = [f.nnz_out(i) for i in range(f.n_out())]
        self.n_work = f.sz_w()
        prog: list[tuple] = []
        for k in range(f.n_instructions()):
            op, ins, outs = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
            if op == ca.OP_INPUT:
                prog.append(("in", outs[0], ins[0], ins[1]))
            elif op == ca.OP_OUTPUT:
                prog.append(("out", ins[0], outs[0], outs[1]))
            elif op == ca.OP_CONST:
                prog.append(("const", outs[0], float(f.instruction_constant(k))))
            elif op in _BINARY:
                prog.append(("bin", outs[0], _BINARY[op], ins[0], ins[1]))
            elif op in _UNARY:
                prog.append(("un", outs[0], _UNARY[op], ins[0]))
            else:
                raise ValueError(f"VectorisedSX: CasADi operation code {op} is not supported")
        self._prog = prog
        self._buf: np.ndarray | None = None
        self._outs: list[np.ndarray] | None = None

    def __call__(self, *inputs: np.ndarray, reuse: bool = False) -> list[np.ndarray]:
        """Evaluate at the ``P`` points of the inputs' last axis.

        Args:
            inputs: ``(n_i, P)`` arrays, one per input of the function.
            reuse: write the outputs into arrays kept by this evaluator and return views of them,
                valid until its next call (saves allocating and first touching them, which costs
                a third of the arithmetic at 26,000 points); by default fresh arrays.
        """
        if len(inputs) != len(self.n_in):
            raise ValueError(f"expected {len(self.n_in)} inputs, got {len(inputs)}")
        P = inputs[0].shape[-1]
        for i, (x, n) in enumerate(zip(inputs, self.n_in)):
            if x.shape != (n, P):
                raise ValueError(f"input {i} must be ({n}, {P}), got {x.shape}")
        # one preallocated row per work slot: every instruction writes into its slot's row
        # (``out=``), so no array is allocated per instruction; the rows are kept between calls
        # (allocating and first touching ~30 MB each call cost as much as the arithmetic)
        if self._buf is None or self._buf.shape[1] < P:
            self._buf = np.empty((self.n_work, P))
        buf = self._buf[:, :P]
        w: list[Any] = [None] * self.n_work
        if reuse:
            if self._outs is None or self._outs[0].size < self.n_out[0] * P:
                self._outs = [np.zeros(n * P) for n in self.n_out]
            outs = [o[: n * P].reshape(n, P) for o, n in zip(self._outs, self.n_out)]  # contiguous
        else:
            outs = [np.zeros((n, P)) for n in self.n_out]
        with np.errstate(all="ignore"):  # inf / NaN come back as they are; the caller decides
            self._run(inputs, buf, w, outs)
        return outs

    def _run(self, inputs, buf, w, outs) -> None:
        for ins in self._prog:
            kind = ins[0]
            if kind == "bin":
                a, b = w[ins[3]], w[ins[4]]
                if isinstance(a, float) and isinstance(b, float):
                    w[ins[1]] = float(ins[2](a, b))
                else:
                    w[ins[1]] = ins[2](a, b, out=buf[ins[1]])
            elif kind == "un":
                a = w[ins[3]]
                w[ins[1]] = float(ins[2](a)) if isinstance(a, float) else ins[2](a, out=buf[ins[1]])
            elif kind == "const":
                w[ins[1]] = ins[2]
            elif kind == "in":
                w[ins[1]] = np.copyto(buf[ins[1]], inputs[ins[2]][ins[3]]) or buf[ins[1]]
            else:
                outs[ins[2]][ins[3]] = w[ins[1]]
