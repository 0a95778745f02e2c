"""Rendering FreeFEM scripts: filters refuse anything unchecked; golden scripts."""

from __future__ import annotations

import importlib.util
import math
import os
import shutil
import time
from pathlib import Path

import pytest

from cupflow.errors import RenderError
from cupflow.fidelities.linear import linear_context, linear_script
from cupflow.freefem import render

GOLDEN = Path(__file__).parents[1] / "golden"


def _regenerate_module():
    spec = importlib.util.spec_from_file_location("golden_regenerate", GOLDEN / "regenerate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("value", [0.0, 1, -2.5, 1e-300, 34.0, 1 / 3, 1665.9999999999986])
def test_num_keeps_full_precision(value):
    text = render.num(value)
    assert float(text) == float(value)
    assert text == repr(float(value))


@pytest.mark.parametrize(
    "value", [math.nan, math.inf, -math.inf, "1.0", '34; exec("rm")', None, True, False, [1.0], 1 + 2j]
)
def test_num_refuses_non_numbers(value):
    with pytest.raises(RenderError):
        render.num(value)


@pytest.mark.parametrize("name", ["mesh.msh", "result.txt", "u_channel.vtu", "displacement_p16.vtu"])
def test_fname_accepts_plain_names(name):
    assert render.fname(name) == f'"{name}"'


@pytest.mark.parametrize(
    "name", ["../mesh.msh", "/tmp/mesh.msh", "a b.msh", "-f", ".hidden", 'x".edp', "dir/mesh.msh", "", 3, "a\nb"]
)
def test_fname_refuses_paths_and_odd_names(name):
    with pytest.raises(RenderError):
        render.fname(name)


def test_ident_is_a_whitelist():
    assert render.ident("MUMPS_seq", quote=True) == '"MUMPS_seq"'
    for bad in ('MUMPS_seq"; system("x', "SuperLu", 1):
        with pytest.raises(RenderError):
            render.ident(bad)


def test_label_only_known_labels():
    assert render.labels([1, 2, 3]) == "1, 2, 3"
    for bad in (0, 99, "1", True, 1.0):
        with pytest.raises(RenderError):
            render.label(bad)


def test_missing_value_raises(tmp_path):
    (tmp_path / "linear.edp").write_text("real mu = {{ mu|num }};\nreal k = {{ kappa|num }};\n")
    with pytest.raises(RenderError, match="kappa"):
        render.render("linear.edp", {"mu": 34.0}, templates=tmp_path)


def test_value_without_a_filter_is_refused(tmp_path):
    (tmp_path / "linear.edp").write_text("real mu = {{ mu }};\n")
    with pytest.raises(RenderError, match="without a checking filter"):
        render.render("linear.edp", {"mu": 34.0}, templates=tmp_path)


def test_unknown_template_is_refused():
    with pytest.raises(RenderError, match="unknown"):
        render.render("evil.edp", {})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mu": math.nan, "nu": 0.49}, "not finite"),
        ({"mu": 34.0, "nu": 0.5}, "Poisson"),
        ({"mu": -1.0, "nu": 0.3}, "positive"),
        ({"mu": 34.0, "nu": 0.49, "element": "p1"}, "element"),
        ({"mu": 34.0, "nu": 0.49, "solver": "superlu"}, "solver"),
        ({"mu": 34.0, "nu": 0.49, "mesh_file": "../x.msh"}, "plain file name"),
    ],
)
def test_linear_context_validates(kwargs, match):
    with pytest.raises(RenderError, match=match):
        linear_context(**kwargs)


def test_packaged_templates_are_found():
    folder = render.packaged_templates()
    assert (folder / "base.edp").is_file() and (folder / "linear.edp").is_file()


def test_user_templates_override_packaged(tmp_path):
    (tmp_path / "linear.edp").write_text('{% extends "base.edp" %}{% block material %}// mine{% endblock %}')
    text = linear_script(templates=tmp_path, mu=34.0, nu=0.49)
    assert "// mine" in text and "gmshload3" in text  # base.edp still comes from the package


def test_an_edited_user_template_is_rendered_anew(tmp_path):
    # the environment is kept for the process's life: its loader must still see the edit
    mine = tmp_path / "linear.edp"
    mine.write_text('{% extends "base.edp" %}{% block material %}// first{% endblock %}')
    assert "// first" in linear_script(templates=tmp_path, mu=34.0, nu=0.49)
    mine.write_text('{% extends "base.edp" %}{% block material %}// second{% endblock %}')
    os.utime(mine, (time.time() + 5, time.time() + 5))  # a later mtime, whatever the clock's grain
    text = linear_script(templates=tmp_path, mu=34.0, nu=0.49)
    assert "// second" in text and "// first" not in text


@pytest.mark.parametrize("name", list(_regenerate_module().CASES))
def test_golden_scripts_rendered_from_a_path_with_spaces(tmp_path, name):
    regen = _regenerate_module()
    spaced = tmp_path / "my cup templates" / "with spaces"
    shutil.copytree(render.packaged_templates(), spaced)
    text = regen.render_case(name, templates=spaced)
    golden = (GOLDEN / name).read_text()
    assert text == golden, f"{name} changed: run python tests/golden/regenerate.py and review the diff"
    assert str(tmp_path) not in text  # no path reaches the script
