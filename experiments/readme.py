"""README's study blocks, and results/README.md's (the studies README, a front door, has no room for), generated: each
block between <!-- results:NAME --> and <!-- /results:NAME --> is the template experiments/readme/NAME.md with its
{{placeholders}} filled from results/NAME/values.json, which the study's report wrote from its runs, or from
results/NAME.json, which a benchmark wrote (nested keys joined by ":"; {{key|.2f}} formats a number); {{@OTHER:key}} takes
the key from results/OTHER's values instead (a block across studies). A template holds no number of its own.

    python -m experiments.readme           # rewrite every block from the committed values
    python -m experiments.readme --check   # exit 1, naming the block, if README differs from what the data give
"""

import json
import os
import re
import sys
from dataclasses import dataclass

from common.cli import UserError
from common.outputs import write_file
from experiments.suites import ROOT

README = os.path.join(ROOT, "README.md")
TEMPLATES = os.path.join(ROOT, "experiments", "readme")
BLOCK = re.compile(r"(<!-- results:([\w-]+) -->\n)(.*?)(<!-- /results:\2 -->)", re.S)
MARKER = re.compile(r"<!-- (/?)results:([\w-]+) -->")
PLACEHOLDER = re.compile(r"\{\{([^{}]+)\}\}")


def flattened(values: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in values.items():
        if isinstance(value, dict):
            flat.update(flattened(value, f"{prefix}{key}:"))
        else:
            flat[prefix + key] = value
    return flat


def study_values(study: str, block: str) -> tuple:
    """(path, flat values) of a study's or a benchmark's committed values; UserError, naming the block that reads them, if
    it has none yet."""
    paths = [os.path.join("results", study, "values.json"), os.path.join("results", f"{study}.json")]
    found = [path for path in paths if os.path.exists(os.path.join(ROOT, path))]
    if not found:
        raise UserError(f"README block {block}: {paths[0]} is missing (run its suite's report first)")
    with open(os.path.join(ROOT, found[0])) as f:
        return found[0], flattened(json.load(f))


def sources(template: str, name: str) -> dict:
    """{study: {placeholder's key: the study's key}} of what a template names: block NAME's own study's, or @OTHER's."""
    named = {}
    for placeholder in PLACEHOLDER.findall(template):
        written = placeholder.split("|")[0]
        study, _, key = written[1:].partition(":") if written.startswith("@") else (name, "", written)
        named.setdefault(study, {})[written] = key
    return named


def render(name: str, template: str | None = None) -> str:
    """The block NAME as its template (the text given, or read from experiments/readme/) and the committed values give it."""
    if template is None:
        with open(os.path.join(TEMPLATES, f"{name}.md")) as f:
            template = f.read()
    values = {}
    for study, keys in sources(template, name).items():
        path, found = study_values(study, name)
        missing = sorted({key for key in keys.values() if key not in found})
        if missing:
            raise UserError(f"experiments/readme/{name}.md names values {path} lacks: {', '.join(missing[:5])}")
        values.update({written: found[key] for written, key in keys.items()})

    def value(match):
        key, _, spec = match.group(1).partition("|")
        return format(values[key], spec) if spec else str(values[key])

    return PLACEHOLDER.sub(value, template).rstrip("\n") + "\n"


def rewritten(text: str) -> str:
    return BLOCK.sub(lambda m: m.group(1) + render(m.group(2)) + m.group(4), text)


def documents() -> list:
    """The files holding blocks: README, the front door, and results/README.md, where the studies README has no room for go."""
    extra = os.path.join(ROOT, "results", "README.md")
    return [README] + ([extra] if os.path.exists(extra) else [])


def read_documents() -> dict:
    """{path: text} of every document, their blocks checked together (UserError as blocks says)."""
    texts = {}
    for path in documents():
        with open(path) as f:
            texts[path] = f.read()
    blocks(texts)
    return texts


def marked(text: str) -> list:
    """The names of a text's blocks in order; UserError for a marker that opens a block it does not close, closes one it did
    not open, or does not stand alone on its line: the check must never pass over a file whose markers are broken."""
    names, open_name = [], None
    for closing, name in MARKER.findall(text):
        if not closing and open_name is None:
            open_name = name
        elif closing and name == open_name:
            names.append(name)
            open_name = None
        else:
            raise UserError(f"README's marker <!-- {'/' if closing else ''}results:{name} --> is unbalanced"
                            + (f" (block {open_name} is still open)" if open_name else " (no block of that name is open)"))
    if open_name is not None:
        raise UserError(f"README's block {open_name} has no end marker <!-- /results:{open_name} -->")
    if [m.group(2) for m in BLOCK.finditer(text)] != names:  # a marker not alone on its line
        raise UserError("README's block markers must each stand alone on a line: <!-- results:NAME --> and <!-- /results:NAME -->")
    return names


def blocks(texts) -> list:
    """The names of the documents' blocks (a text, or {path: text}); UserError for broken markers, a block given twice
    (in one file or across both), a template with no block or a block with no template."""
    names = [name for text in ([texts] if isinstance(texts, str) else texts.values()) for name in marked(text)]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UserError(f"README has the block(s) {', '.join(twice)} twice")
    templates = sorted(os.path.splitext(f)[0] for f in os.listdir(TEMPLATES) if f.endswith(".md"))
    missing, unknown = [t for t in templates if t not in names], [n for n in names if n not in templates]
    if missing:
        raise UserError(f"README lacks the block(s) {', '.join(missing)} (experiments/readme/ has their templates; a block goes in "
                        "README.md or results/README.md)")
    if unknown:
        raise UserError(f"README has block(s) with no template in experiments/readme/: {', '.join(unknown)}")
    return names


def update(args=None):
    """Rewrite the documents' blocks (a report just wrote its values); blocks whose values are not there yet are left as they are."""
    def one(match):
        name = match.group(2)
        path = os.path.join(TEMPLATES, f"{name}.md")
        if not os.path.exists(path):
            return match.group(0)
        with open(path) as f:
            template = f.read()
        if args is not None and os.path.abspath(args.out_dir) not in {os.path.join(ROOT, "results", s) for s in sources(template, name)}:
            return match.group(0)  # a report elsewhere, or of a study this block does not read
        try:
            return match.group(1) + render(name, template) + match.group(4)
        except UserError:
            return match.group(0)

    for path, text in read_documents().items():
        new = BLOCK.sub(one, text)
        if new != text:
            write_file(path, new, replace=True)  # blocks regenerated from the committed values: the document's own artefact


def differing() -> list:
    """The names of the blocks README or results/README.md shows otherwise than the committed data give them (UserError for
    broken markers)."""
    return [m.group(2) for text in read_documents().values() for m in BLOCK.finditer(text) if m.group(3) != render(m.group(2))]


@dataclass
class Args:
    check: bool = False
    """change nothing: exit 1, naming the blocks, if README differs from what the committed values give (or its markers are broken)"""


def main(args: Args):
    if args.check:
        bad = differing()
        if bad:
            print(f"error: README's block(s) {', '.join(bad)} differ from what their values give: python -m experiments.readme",
                  file=sys.stderr)
            raise SystemExit(1)
        print("README's blocks are as the committed values give them")
        return
    texts = read_documents()
    new = {path: rewritten(text) for path, text in texts.items()}  # every block first: a block that fails leaves them as they were
    for path, text in new.items():
        write_file(path, text, replace=True)


if __name__ == "__main__":
    from common.cli import parse_args, run_command

    run_command(main, parse_args(Args))
