"""The README tells the truth about the code: the parameter table is the one the metadata
generates, and every file and function of the "Where is ..." table exists."""
import ast

import pytest

from lyapet_ros.report.params_doc import BEGIN, END, markdown, update_readme

from conftest import ROOT

README = (ROOT / "README.md").read_text()


def test_parameter_table_is_generated_from_the_metadata():
    assert README.count(BEGIN) == 1 and README.count(END) == 1
    assert update_readme(README) == README, \
        "run: python -m lyapet_ros.report.params_doc --write README.md"
    table = markdown()
    for name in ("`sigma`", "`x0`", "`model_params.tau`", "`design_params.k`", "`u_min`",
                 "`settle_timeout`", "`loss`"):
        assert f"| {name} |" in table


def where_is_rows():
    section = README.split("## Where is ...", 1)[1].split("\n## ", 1)[0]
    rows = [r.strip().strip("|").split("|") for r in section.splitlines()
            if r.startswith("| ") and not r.startswith("| paper")]
    return [(cells[0].strip(), cells[2].strip(), cells[3].strip()) for cells in rows]


def defined_names(path):
    tree = ast.parse(path.read_text())
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
            if isinstance(node, ast.ClassDef):
                names |= {f"{node.name}.{b.name}" for b in node.body
                          if isinstance(b, (ast.FunctionDef, ast.ClassDef))}
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {t.id for t in targets if isinstance(t, ast.Name)}
    return names


ROWS = where_is_rows()


def test_where_is_covers_the_paper():
    labels = " ".join(r[0] for r in ROWS)
    for label in ("alg1", "alg2", "alg2+", "alg3", "conv-rate1", "tau1", "tau-min", "tau2",
                  "def-mu", "non-degen1", "Appendix A", "Appendix B", "trigger-periodic"):
        assert label in labels, label


@pytest.mark.parametrize("paper, files, funcs", ROWS, ids=[r[0] for r in ROWS])
def test_where_is_names_existing_code(paper, files, funcs):
    paths = [ROOT / "src" / f.strip().split("/")[0] / f.strip() for f in files.split(",")]
    for p in paths:
        assert p.is_file(), p
    known = set().union(*(defined_names(p) for p in paths))
    for f in funcs.split(","):
        assert f.strip() in known, (paper, f, files)


def test_the_result_schema_doc_is_generated_from_the_dataclasses():
    from lyapet_ros.report.schema_doc import markdown as schema
    doc = (ROOT / "docs" / "result_schema.md").read_text()
    assert doc == schema(), "run: python -m lyapet_ros.report.schema_doc --write " \
                            "docs/result_schema.md"
    for row in ("| `dds.messages.control` | int |", "| `dds.tally_complete` | bool |",
                "| `samples_published` | int |", "| `certificate_violations` | list |"):
        assert row in doc
