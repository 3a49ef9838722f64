"""No pickle and no code execution from data anywhere in the package (issue 8).

The scan walks the syntax tree (not the text), so docstrings that mention
`eval()` do not count and nested calls inside `torch.load(...)` are handled.
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
UNSAFE_MODULES = {"pickle", "cPickle", "dill", "joblib", "shelve", "marshal"}


def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return ""


def _kw_true(call: ast.Call, name: str) -> bool:
    return any(k.arg == name and isinstance(k.value, ast.Constant) and k.value.value is True for k in call.keywords)


def find_unsafe(source: str, label: str = "<src>") -> list[str]:
    hits = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            for n in names:
                if n.split(".")[0] in UNSAFE_MODULES:
                    hits.append(f"{label}:{node.lineno}: imports {n}")
        elif isinstance(node, ast.Call):
            fn = _dotted(node.func)
            if fn in ("eval", "exec", "builtins.eval", "builtins.exec"):
                hits.append(f"{label}:{node.lineno}: {fn}()")
            if fn.endswith("torch.load"):
                if not _kw_true(node, "weights_only"):
                    hits.append(f"{label}:{node.lineno}: torch.load without weights_only=True")
            if _kw_true(node, "allow_pickle"):
                hits.append(f"{label}:{node.lineno}: allow_pickle=True")
            if fn == "yaml.load":
                hits.append(f"{label}:{node.lineno}: yaml.load (use yaml.safe_load)")
    return hits


def test_package_has_no_unsafe_deserialisation():
    hits = []
    for folder in ("gsmap", "cli"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            hits += find_unsafe(path.read_text(), str(path.relative_to(ROOT)))
    assert not hits, "\n".join(hits)


def test_scanner_catches_violations():
    bad = ("import pickle\nfrom joblib import load\nx = torch.load(str(f))\ny = eval(s)\n"
           "np.load(p, allow_pickle=True)\nyaml.load(t)\n")
    hits = find_unsafe(bad)
    assert len(hits) == 6, hits
    ok = ('"""calls `eval()` in prose"""\ntorch.load(str(path), map_location="cpu", weights_only=True)\n'
          "model.eval()\nnp.load(p)\n")
    assert find_unsafe(ok) == []
