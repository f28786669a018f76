"""Every code block of the README runs: the Python blocks in order in one namespace, the shell
blocks' `jaxsph` commands as subprocesses, and the install and test commands are the ones
`.ci/run` runs. A block may carry a `<!-- readme-test: old -> new; ... -->` comment on the
line before it that shrinks its arguments; each `old` must occur in the block."""

import os
import pathlib
import re
import shlex
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
_BLOCK = re.compile(r"(?:<!-- readme-test: (?P<marker>.*?) -->\n)?```(?P<lang>\w+)\n(?P<code>.*?)```", re.S)


def _blocks():
    text = (ROOT / "README.md").read_text()
    return [(m["lang"], m["code"], m["marker"]) for m in _BLOCK.finditer(text)]


def _shrink(code, marker, tmp):
    for pair in (marker or "").split(";"):
        if not pair.strip():
            continue
        old, new = (part.strip() for part in pair.split("->"))
        assert old in code, f"readme-test marker: {old!r} is not in the block"
        code = code.replace(old, new.replace("{tmp}", str(tmp)))
    return code


def test_every_block_is_python_or_bash():
    langs = {lang for lang, _, _ in _blocks()}
    assert langs <= {"python", "bash"}, langs
    assert sum(lang == "python" for lang, _, _ in _blocks()) >= 4


@pytest.mark.slow
def test_python_blocks_run_in_order(tmp_path):
    """In a fresh process, since a block may change process-wide JAX settings (the
    persistent compilation cache) or register a term."""
    code = [_shrink(code, marker, tmp_path) for lang, code, marker in _blocks() if lang == "python"]
    code.append('assert res.status.ok, res.status.message\nassert all(s.ok for s in sw.status), sw.status\n'
                'print("README OK")\n')
    script = tmp_path / "readme_blocks.py"
    script.write_text("\n".join(code))
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path,
                          env=dict(os.environ, JAX_PLATFORMS="cpu"), timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "README OK" in proc.stdout


def test_shell_blocks_run_or_are_what_ci_runs(tmp_path):
    ci = (ROOT / ".ci" / "run").read_text()
    ran = 0
    for lang, code, marker in _blocks():
        if lang != "bash":
            continue
        for line in _shrink(code, marker, tmp_path).splitlines():
            command = line.split("#", 1)[0].strip()
            if not command:
                continue
            words = shlex.split(command)
            if words[0] == "jaxsph":
                proc = subprocess.run([sys.executable, "-m", "jaxsph", *words[1:]], capture_output=True, text=True,
                                      cwd=tmp_path, env=dict(os.environ, JAX_PLATFORMS="cpu"), timeout=600)
                assert proc.returncode == 0, proc.stderr[-2000:]
                ran += 1
            elif words[:3] == ["pip", "install", "-e"] or words[:4] == ["python", "-m", "pip", "install"]:
                assert "pip install" in ci and f'-e "{words[-1]}"' in ci, command
            elif words[:3] == ["python", "-m", "pytest"]:
                assert " ".join(words) in ci, command
            else:
                pytest.fail(f"README shell command neither run here nor by .ci/run: {command}")
    assert ran >= 1
