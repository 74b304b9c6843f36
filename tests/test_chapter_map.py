"""The README's chapter map stays true to the code: every equation it cites is a comment on the line it names,
every equation comment in a script is in the map, and every Table 7.1 entry names what is on its line.

After an edit moves lines, `python tests/test_chapter_map.py` rewrites both tables of the README with the
current line numbers (keeping their wording), and the test passes again.
"""

import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
README = os.path.join(ROOT, "README.md")
SCRIPTS = ["dqn.py", "double_dqn.py", "ddpg.py", "td3.py", "sac_continuous.py", "sac_discrete.py"]
EQUATION = re.compile(r"\(7\.\d+\)")
TABLE_7_1_ROWS = ["data", "networks", "critic loss", "target", "actor loss", "target update"]
TABLE_7_1_ROWS += ["overestimation fix", "actions"]


def script_lines(script):
    with open(os.path.join(ROOT, script)) as f:
        return f.read().splitlines()


def equations_in_code():
    """{(equation, script): [line numbers]} of every `(7.N)` in a comment or docstring of the scripts."""
    found = {}
    for script in SCRIPTS:
        for number, line in enumerate(script_lines(script), start=1):
            for equation in EQUATION.findall(line):
                found.setdefault((equation, script), []).append(number)
    return found


def equation_rows(readme):
    """[(equation, what, {script: [line numbers]})] of the README's equation table."""
    rows = []
    for line in readme.splitlines():
        if line.startswith("| (7."):
            equation, what, where = [cell.strip() for cell in line.strip("|").split("|")]
            places = {}
            for part in where.split(";"):
                script, numbers = part.split(":")
                places[script.strip().strip("`")] = [int(n) for n in numbers.split(",")]
            rows.append((equation, what, places))
    return rows


def table_7_1_rows(readme):
    """[(row name, {script: [(snippet, line number)]})] of the README's map of Table 7.1 onto the scripts."""
    lines = readme.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| Table 7.1 |"))
    header = [cell.strip().strip("`") for cell in lines[start].strip("|").split("|")][1:]
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        name, *cells = [cell.strip() for cell in line.strip("|").split("|")]
        entries = {script: re.findall(r"`([^`]+)` (\d+)", cell) for script, cell in zip(header, cells)}
        rows.append((name, {s: [(snippet, int(n)) for snippet, n in e] for s, e in entries.items()}))
    return rows


def read_readme():
    with open(README) as f:
        return f.read()


def test_every_equation_in_the_map_is_on_the_lines_it_names():
    rows = equation_rows(read_readme())
    assert rows, "the README has no equation table"
    for equation, _, places in rows:
        for script, numbers in places.items():
            lines = script_lines(script)
            for n in numbers:
                assert equation in lines[n - 1], f"README: {equation} at {script}:{n}, which is {lines[n - 1]!r}"


def test_every_equation_comment_in_the_scripts_is_in_the_map():
    in_readme = {(eq, s): numbers for eq, _, places in equation_rows(read_readme()) for s, numbers in places.items()}
    assert equations_in_code() == in_readme, "run `python tests/test_chapter_map.py` to rewrite the README's map"


def test_every_table_7_1_entry_names_what_is_on_its_line():
    rows = table_7_1_rows(read_readme())
    assert [name for name, _ in rows] == TABLE_7_1_ROWS
    for name, cells in rows:
        assert set(cells) == set(SCRIPTS)
        for script, entries in cells.items():
            lines = script_lines(script)
            for snippet, n in entries:
                assert snippet in lines[n - 1], f"Table 7.1 {name}: {snippet!r} is not at {script}:{n}"


def where(script, snippet):
    """The line of a snippet: its definition when it names a function or class, else its first appearance."""
    lines = script_lines(script)
    for pattern in (f"def {snippet}(", f"class {snippet}(", snippet):
        for number, line in enumerate(lines, start=1):
            if pattern in line:
                return number
    raise SystemExit(f"{snippet!r} is not in {script}")


def rewrite_readme():
    """Rewrite both tables with the lines the code has now, keeping the README's wording."""
    readme = read_readme()
    what = {equation: text for equation, text, _ in equation_rows(readme)}
    by_equation = {}
    for (equation, script), numbers in equations_in_code().items():
        by_equation.setdefault(equation, {})[script] = numbers
    table = []
    for equation in sorted(by_equation, key=lambda e: int(e[3:-1])):
        places = "; ".join(
            f"`{s}`: {', '.join(map(str, by_equation[equation][s]))}" for s in SCRIPTS if s in by_equation[equation]
        )
        table.append(f"| {equation} | {what.get(equation, 'TODO: what it is')} | {places} |")
    lines = readme.splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("| (7."))
    last = max(i for i, line in enumerate(lines) if line.startswith("| (7."))
    lines[first : last + 1] = table

    start = next(i for i, line in enumerate(lines) if line.startswith("| Table 7.1 |"))
    for i, (name, cells) in enumerate(table_7_1_rows("\n".join(lines)), start=start + 2):
        row = [
            ", ".join(f"`{snippet}` {where(s, snippet)}" for snippet, _ in cells[s]) if cells[s] else "—"
            for s in SCRIPTS
        ]
        lines[i] = f"| {name} | " + " | ".join(row) + " |"
    with open(README, "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    rewrite_readme()
    print(f"rewrote the chapter map of {README}", file=sys.stderr)
