"""core.isa: every numeric library on AVX2 kernels, so a seed gives the same result on AMD
(AVX2) and Intel (AVX-512) machines; the user's own settings and the opt-out are kept."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from optlib.core.isa import PINNED, pin_isa


def test_pin_sets_what_is_unset_and_keeps_the_users_choice():
    env: dict[str, str] = {"MKL_CBWR": "COMPATIBLE"}
    done = pin_isa(env)
    assert env["MKL_CBWR"] == "COMPATIBLE" and "MKL_CBWR" not in done
    assert {k: env[k] for k in PINNED if k != "MKL_CBWR"} == done
    assert env["ATEN_CPU_CAPABILITY"] == "avx2" and env["OPENBLAS_CORETYPE"] == "Haswell"
    assert pin_isa(env) == {}  # idempotent
    native = {"OPTLIB_NATIVE_ISA": "1"}
    assert pin_isa(native) == {} and native == {"OPTLIB_NATIVE_ISA": "1"}


def _fresh(code: str):
    """The JSON that ``code`` prints last in a new interpreter with no pin set beforehand."""
    env = {k: v for k, v in os.environ.items() if k not in PINNED and k != "OPTLIB_NATIVE_ISA"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_optlib_runs_torch_and_numpy_on_avx2_kernels():
    code = (
        "import json, optlib, numpy, torch\n"
        "from numpy._core._multiarray_umath import __cpu_features__ as f\n"
        "print(json.dumps([torch.backends.cpu.get_cpu_capability(),"
        " bool(f.get('X86_V4')), bool(f.get('AVX512_ICL'))]))"
    )
    capability, v4, icl = _fresh(code)
    assert capability in ("AVX2", "DEFAULT")  # DEFAULT: a CPU without AVX2
    assert not v4 and not icl  # numpy's AVX-512 dispatch is off


def test_import_optlib_pins_before_numpy_or_torch_loads_on_any_cpu():
    """The pin is set before the first import of numpy or torch (what a CPU without AVX-512
    cannot show through the kernels themselves: before, a module imported above pin_isa()
    loaded numpy first, which only an AVX-512 host's dispatch revealed)."""
    code = (
        "import json, os, sys\n"
        "seen = {}\n"
        "class Watch:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name in ('numpy', 'torch') and name not in seen:\n"
        "            seen[name] = os.environ.get('ATEN_CPU_CAPABILITY')\n"
        "        return None\n"
        "sys.meta_path.insert(0, Watch())\n"
        "import optlib, optlib.cli.main\n"
        "print(json.dumps(seen))"
    )
    seen = _fresh(code)
    assert "numpy" in seen and all(v == "avx2" for v in seen.values()), seen
