"""Single-operator mutants of a Python module, made mechanically with `ast` (for tests/test_check_mutants.py).

Each mutant changes one node of the module's code by one operator:
- comparison: strictness changed (< ↔ <=, > ↔ >=), direction flipped (< → >, <= → >=, ...), == ↔ !=;
- sign: + ↔ − between two terms, a unary minus dropped;
- term dropped: a ± b → a (or b for +), a·b → a or b, a/b → a, a**b → a;
- clause dropped: one operand of `and`/`or`, or of a bitwise & (numpy's elementwise `and`);
- constant changed: c → 0 and c → 2c (c ≠ 0), 0 → 1 and 0 → −1.
A mutant is named by the function it lives in and the expression before → after, e.g.
"intersect_triangle (line 49): u < -EDGE_EPS or u > 1.0 + EDGE_EPS → u > 1.0 + EDGE_EPS" (the line
in the module's file).
"""

import ast
import copy
from dataclasses import dataclass

_STRICTNESS = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt}
_FLIPPED = {ast.Lt: ast.Gt, ast.LtE: ast.GtE, ast.Gt: ast.Lt, ast.GtE: ast.LtE, ast.Eq: ast.NotEq,
            ast.NotEq: ast.Eq}


@dataclass
class Mutant:
    name: str  # "function: before → after"
    function: str  # the module-level function it changes ("" for a module-level constant)
    tree: ast.Module

    def namespace(self):
        """The mutated module, executed: its globals."""
        code = compile(self.tree, f"<mutant {self.name}>", "exec")
        scope = {"__name__": "mutant"}
        exec(code, scope)
        return scope


def _replacements(node):
    """(kind, new node) for every single-operator mutation of `node` itself."""
    out = []
    if isinstance(node, ast.Compare) and len(node.ops) == 1:
        op = type(node.ops[0])
        for table, kind in ((_STRICTNESS, "strictness"), (_FLIPPED, "flipped")):
            if op in table:
                out.append((kind, ast.Compare(node.left, [table[op]()], node.comparators)))
    elif isinstance(node, ast.BinOp):
        op = type(node.op)
        if op is ast.Add:
            out += [("sign", ast.BinOp(node.left, ast.Sub(), node.right)), ("term dropped", node.left),
                    ("term dropped", node.right)]
        elif op is ast.Sub:
            out += [("sign", ast.BinOp(node.left, ast.Add(), node.right)), ("term dropped", node.left)]
        elif op is ast.Mult:
            out += [("term dropped", node.left), ("term dropped", node.right)]
        elif op in (ast.Div, ast.Pow):
            out += [("term dropped", node.left)]
        elif op is ast.BitAnd:
            out += [("clause dropped", node.left), ("clause dropped", node.right)]
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        out.append(("sign", node.operand))
    elif isinstance(node, ast.BoolOp) and len(node.values) > 1:
        for k in range(len(node.values)):
            rest = node.values[:k] + node.values[k + 1:]
            out.append(("clause dropped", rest[0] if len(rest) == 1 else ast.BoolOp(node.op, rest)))
    elif isinstance(node, ast.Constant) and type(node.value) in (int, float):
        values = (1, -1) if node.value == 0 else (0, 2 * node.value)
        out += [("constant", ast.Constant(type(node.value)(v))) for v in values]
    return out


def mutants(source):
    """Every single-operator mutant of the module `source`, in the order of the code."""
    tree = ast.parse(source)
    found, names = [], {}
    # number the nodes in a fixed walk; a mutant is the tree with one of them replaced
    order = [(top, node) for top in tree.body if not isinstance(top, (ast.Import, ast.ImportFrom))
             for node in ast.walk(top)]
    for index, (top, node) in enumerate(order):
        for kind, new in _replacements(node):
            mutated = copy.deepcopy(tree)
            target = [n for t in mutated.body if not isinstance(t, (ast.Import, ast.ImportFrom)) for n in ast.walk(t)]
            _replace(mutated, target[index], copy.deepcopy(new))
            ast.fix_missing_locations(mutated)
            function = top.name if isinstance(top, ast.FunctionDef) else ""
            before, after = ast.unparse(node), ast.unparse(new)
            name = f"{function or 'module'} (line {node.lineno}): {before} → {after}"
            names[name] = names.get(name, 0) + 1
            if names[name] > 1:
                name += f" (#{names[name]})"
            found.append(Mutant(name, function, mutated))
    return found


def _replace(tree, old, new):
    for parent in ast.walk(tree):
        for field, value in ast.iter_fields(parent):
            if value is old:
                setattr(parent, field, new)
                return
            if isinstance(value, list):
                for k, item in enumerate(value):
                    if item is old:
                        value[k] = new
                        return
    raise AssertionError("node not found")
