"""``robokin fk --symbolic``: sympy matrices that evaluate to Pinocchio's, and ``--check``."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from dh_reference import arm_toml, random_arm

from robokin.cli import main
from robokin.kinematics.reference import dh_frames, fk
from robokin.model.convert import convert
from robokin.model.expr import Expression
from robokin.model.tables import BUILTIN_ARMS, load_table, parse_table
from robokin.symbolic import derive, evaluate, number, report, to_sympy
from robokin.symbolic.check import check

ANTHRO_T3 = """# T_3^0 of the anthropomorphic arm, by hand
c1*c23, -c1*s23,  s1, c1*(l3*c23 + l2*c2)
s1*c23, -s1*s23, -c1, s1*(l3*c23 + l2*c2)
s23      c23      0   l3*s23+l2*s2+l1
0 0 0 1
"""


@pytest.fixture(scope="module")
def derived() -> dict[str, object]:
    return {arm: derive(load_table(arm)) for arm in BUILTIN_ARMS}


@pytest.mark.parametrize("arm", BUILTIN_ARMS)
def test_symbolic_matrices_are_pinocchios_numbers(arm: str, derived: dict) -> None:
    fk_ = derived[arm]
    table = load_table(arm)
    rng = np.random.default_rng(11)
    lower, upper = table.limits()
    for q in rng.uniform(lower, upper, size=(4, table.n)):
        frames = dict(dh_frames(table, q))
        previous = np.eye(4)
        for i in range(1, table.n + 1):
            T_i = frames[f"frame{i}"]
            np.testing.assert_allclose(evaluate(fk_.T[i - 1], fk_, q), T_i, atol=1e-12)
            A_i = np.linalg.inv(previous) @ T_i
            np.testing.assert_allclose(evaluate(fk_.A[i - 1], fk_, q), A_i, atol=1e-12)
            previous = T_i
        np.testing.assert_allclose(evaluate(fk_.T[-1], fk_, q), fk(table, q), atol=1e-12)


@pytest.mark.parametrize("arm", BUILTIN_ARMS)
def test_parameters_are_symbols_not_numbers(arm: str, derived: dict) -> None:
    """At other parameter values the same matrices still match Pinocchio's model."""
    fk_ = derived[arm]
    table = load_table(arm)
    changed = {name: value * (1.3 + 0.1 * k) for k, (name, value) in enumerate(table.parameters)}
    assert {str(s) for s in fk_.T[-1].free_symbols} >= set(changed)
    q = np.random.default_rng(5).uniform(*table.limits())
    np.testing.assert_allclose(
        evaluate(fk_.T[-1], fk_, q, changed), fk(table.with_parameters(changed), q), atol=1e-12
    )


def test_modified_tables_with_base_and_tool() -> None:
    text = (
        Path(load_table("rrrr").source)
        .read_text()
        .replace(
            "[parameters]",
            '[base]\nxyz = [0.1, -0.2, "l1"]\nrpy = [0.3, "pi / 2", -0.4]\n\n'
            '[tool]\nxyz = [0.0, 0.0, "l4"]\nrpy = ["pi", 0.0, 0.2]\n\n[parameters]',
        )
    )
    table, _ = convert(parse_table(text), "modified")
    fk_ = derive(table)
    for q in np.random.default_rng(2).uniform(-3.0, 3.0, size=(3, 4)):
        B, N, tool = (evaluate(M, fk_, q) for M in (fk_.base, fk_.T[-1], fk_.tool))
        np.testing.assert_allclose(B @ N @ tool, fk(table, q), atol=1e-12)
        np.testing.assert_allclose(B, dict(dh_frames(table, q))["frame0"], atol=1e-12)


@pytest.mark.parametrize(("n", "convention"), [(4, "standard"), (3, "modified")])
def test_random_arms_with_offsets_of_both_joint_types(n: int, convention: str) -> None:
    """Nonzero theta and d offsets on revolute and prismatic rows, any twist, base and tool."""
    rng = np.random.default_rng(n)
    arm = random_arm(rng, n, convention, base_pitch=None, tool_pitch=None)
    assert {row.type for row in arm.rows} == {"revolute", "prismatic"}
    table = parse_table(arm_toml(arm))
    fk_ = derive(table)
    for q in rng.uniform(*table.limits(), size=(2, n)):
        frames = dict(dh_frames(table, q))
        B = evaluate(fk_.base, fk_, q)
        for i in range(1, n + 1):
            np.testing.assert_allclose(B @ evaluate(fk_.T[i - 1], fk_, q), frames[f"frame{i}"],
                                       atol=1e-12)  # fmt: skip
        np.testing.assert_allclose(B @ evaluate(fk_.T[-1], fk_, q) @ evaluate(fk_.tool, fk_, q),
                                   fk(table, q), atol=1e-12)  # fmt: skip


def test_anthropomorphic_is_specs_closed_form(derived: dict) -> None:
    """SPEC §2's closed form, typed in by hand, entry by entry."""
    fk_ = derived["anthropomorphic"]
    q1, q2, q3 = fk_.q
    l1, l2, l3 = (fk_.parameters[k] for k in ("l1", "l2", "l3"))
    c1, s1, c2, s2 = sp.cos(q1), sp.sin(q1), sp.cos(q2), sp.sin(q2)
    c23, s23 = sp.cos(q2 + q3), sp.sin(q2 + q3)
    closed = sp.Matrix(
        [
            [c1 * c23, -c1 * s23, s1, c1 * (l3 * c23 + l2 * c2)],
            [s1 * c23, -s1 * s23, -c1, s1 * (l3 * c23 + l2 * c2)],
            [s23, c23, 0, l3 * s23 + l2 * s2 + l1],
            [0, 0, 0, 1],
        ]
    )
    T = fk_.T[-1]
    for r in range(4):
        for c in range(4):
            assert sp.simplify(T[r, c] - closed[r, c]) == 0, (r, c, T[r, c])


def test_short_notation_in_text_and_latex(derived: dict) -> None:
    text = report(derived["rrrr"])
    assert "c1*(c2*l2 + c23*l3 + c234*l4)" in text and "T_4^0 =" in text
    matrices = "".join(line for line in text.splitlines() if not line.startswith("#"))
    assert "cos(" not in matrices and "sin(" not in matrices
    latex = report(derived["anthropomorphic"], latex=True)
    assert "T_{3}^{0} = \\begin{bmatrix}" in latex and "c_{1} c_{23}" in latex
    assert latex.count("\\begin{bmatrix}") == latex.count("\\end{bmatrix}") == 4


def test_numbers_become_exact_where_they_are() -> None:
    assert number(math.pi / 2) == sp.pi / 2 and number(-math.pi) == -sp.pi
    assert number(3.0) == 3 and isinstance(number(0.3), sp.Float)
    l1 = sp.Symbol("l1", positive=True)
    assert to_sympy(Expression.parse("sqrt(l1**2) * cos(pi / 2)"), {"l1": l1}) == 0
    assert to_sympy(Expression.parse("atan2(l1, 2) - l1"), {"l1": l1}) == sp.atan2(l1, 2) - l1


# ---------------------------------------------------------------------------- --check


def test_a_correct_matrix_matches(tmp_path: Path, derived: dict) -> None:
    path = tmp_path / "mine.txt"
    path.write_text(ANTHRO_T3)
    assert check(derived["anthropomorphic"], path).ok


def test_one_wrong_entry_is_named(tmp_path: Path, derived: dict) -> None:
    path = tmp_path / "wrong.txt"
    path.write_text(ANTHRO_T3.replace("s1*(l3*c23 + l2*c2)", "s1*(l3*c3 + l2*c2)"))
    result = check(derived["anthropomorphic"], path)
    assert [(d.row, d.column, d.line) for d in result.differences] == [(2, 4, 3)]
    fk_ = derived["anthropomorphic"]
    q1, q2, q3 = fk_.q
    expected = fk_.parameters["l3"] * sp.sin(q1) * (sp.cos(q3) - sp.cos(q2 + q3))
    assert sp.simplify(result.differences[0].difference - expected) == 0


def test_check_command_exit_status(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good, wrong = tmp_path / "good.txt", tmp_path / "wrong.txt"
    good.write_text(ANTHRO_T3)
    wrong.write_text(ANTHRO_T3.replace("l3*s23+l2*s2+l1", "2*s23+2*s2+2"))
    assert main(["fk", "anthropomorphic", "--symbolic", "--check", str(good)]) == 0
    assert "all 16 entries agree" in capsys.readouterr().out
    assert main(["fk", "anthropomorphic", "--check", str(wrong)]) == 1
    out = capsys.readouterr().out
    assert "DIFFERS" in out and "1 of 16 entries differ" in out and "row 3, column 4" in out
    assert "equal only at the table's values" in out


@pytest.mark.parametrize(
    ("text", "line", "message"),
    [
        ("c1 c23 s1\n", 1, "row 1 has 3 entries, expected 4"),
        ("c1,s1,0,0\n\ns1,c1,0,x9\n", 3, "unknown name 'x9'"),
        ("c1,s1,0,0\n__import__('os').system('touch PWNED'),0,0,0\n", 2, "row 2, column 1"),
        ("c1,s1,0,().__class__\n", 1, "row 1, column 4"),
        ("c1,s1,0,l1^2\n", 1, "use ** for powers"),
        ("c1,s1,0,cos(q1\n", 1, "unbalanced '('"),
        ("c1,s1,0,c15\n", 1, "unknown name 'c15'"),
        ("c1,s1,0,0\n0,0,0,1\n", 2, "expected 4 rows"),
        ("1,0,0,0\n0,1,0,0\n0,0,1,0\n0,0,0,1\n0,0,0,1\n", 5, "more than 4 rows"),
        # sympy would overflow, divide by zero, or compute 10**(10**10) for ever
        ("c1,s1,0,0\n0,0,0,1e999\n", 2, "row 2, column 4: '1e999' is not finite"),
        ("c1,s1,0,1/0\n", 1, "division by zero"),
        ("c1,s1,0,10**10**10\n", 1, "value too large"),
        ("c1,s1,0,(c1+s1+c2+s2)**2000\n", 1, "exponent 2000 too large"),
    ],
)
def test_malformed_check_files_end_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, line: int, message: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "bad.txt"
    path.write_text(text)
    assert main(["fk", "anthropomorphic", "--symbolic", "--check", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"robokin: error: {path}:{line}: "), err
    assert message in err[0]
    assert not (tmp_path / "PWNED").exists()


def test_plain_fk_does_not_import_sympy() -> None:
    code = (
        "import sys\nfrom robokin.cli import main\n"
        "assert main(['fk', 'anthropomorphic', '0', '0', '0']) == 0\n"
        "print('sympy' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_symbolic_takes_no_joint_values(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fk", "anthropomorphic", "1", "2", "3", "--symbolic"]) == 2
    assert "takes no joint values" in capsys.readouterr().err
