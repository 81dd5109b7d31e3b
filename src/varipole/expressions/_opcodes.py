"""The expression tape's instruction set, shared by the recorder (:mod:`._tape`) and numba's interpreter.

An instruction is ``(opcode, destination slot, operand slots x, y, w)``; the
C interpreter (``_ctape.c``) numbers them alike.
"""

#: Times per block: the VM's registers (slots x BLOCK) stay in the L1/L2 cache.
BLOCK = 256

_ADD, _MUL, _DIV, _POW, _SIN, _COS, _TAN, _EXP, _LOG, _SQRT, _MULADD, _MULADDC = range(12)
_UNARY = {"sin": _SIN, "cos": _COS, "tan": _TAN, "exp": _EXP, "log": _LOG, "sqrt": _SQRT}
