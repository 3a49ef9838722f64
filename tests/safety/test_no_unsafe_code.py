"""No pickle and no code execution from data anywhere in the package (issue 8)."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PATTERNS = {
    "pickle": re.compile(r"^\s*(import pickle|from pickle|import cPickle)|pickle\.loads?\(|joblib\.load", re.M),
    "torch.load without weights_only=True": re.compile(r"torch\.load\((?![^)]*weights_only\s*=\s*True)[^)]*\)"),
    "eval/exec": re.compile(r"(?<![\w.])(eval|exec)\s*\("),
    "allow_pickle=True": re.compile(r"allow_pickle\s*=\s*True"),
    "yaml.load (unsafe)": re.compile(r"yaml\.load\((?![^)]*SafeLoader)"),
}


def _sources():
    for folder in ("gsmap", "cli"):
        yield from (ROOT / folder).rglob("*.py")


def test_package_has_no_unsafe_deserialisation():
    hits = []
    for path in _sources():
        text = path.read_text()
        for what, pat in PATTERNS.items():
            for m in pat.finditer(text):
                line = text[: m.start()].count("\n") + 1
                hits.append(f"{path.relative_to(ROOT)}:{line}: {what}")
    assert not hits, "\n".join(hits)


def test_scanner_catches_violations(tmp_path):
    bad = "import pickle\nx = torch.load(f)\ny = eval(s)\nnp.load(p, allow_pickle=True)\n"
    found = [w for w, p in PATTERNS.items() if p.search(bad)]
    assert set(found) >= {"pickle", "torch.load without weights_only=True", "eval/exec", "allow_pickle=True"}
    ok = "torch.load(path, weights_only=True)\nmodel.eval()\n"
    assert not [w for w, p in PATTERNS.items() if p.search(ok)]
