"""The numba cache stamp: kernel edits drop compiled code, other edits keep it."""

import os

from gradmesh import _numba_cache


def _write(path, text):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write(text)


def _package(tmp_path):
    root = tmp_path / "pkg"
    _write(str(root / "__init__.py"), "from . import front\n")
    _write(str(root / "_kernels.py"),
           "from numba import njit\nfrom ._shared import K\nfrom .sub import (\n    _helper,\n)\n\n"
           "@njit(cache=True)\ndef f(x):\n    return x * K\n")
    _write(str(root / "_shared.py"), "K = 2\n")
    _write(str(root / "sub" / "__init__.py"), "")
    _write(str(root / "sub" / "_helper.py"), "H = 1\n")
    _write(str(root / "front.py"), "import numba\nfrom ._kernels import f\n")
    return root


def _compiled(root):
    cache = root / "__pycache__" / "_kernels.f-5.py311.nbi"
    _write(str(cache), "compiled")
    return cache


def test_kernel_sources_are_the_compiled_modules_and_their_imports(tmp_path):
    root = _package(tmp_path)
    got = {os.path.relpath(p, root) for p in _numba_cache.kernel_sources(str(root))}
    # ``from .sub import _helper`` runs sub/__init__.py too.
    assert got == {"_kernels.py", "_shared.py", os.path.join("sub", "__init__.py"),
                   os.path.join("sub", "_helper.py")}


def test_editing_a_module_no_kernel_imports_keeps_the_cache(tmp_path):
    root = _package(tmp_path)
    _numba_cache.refresh(str(root))
    cache = _compiled(root)
    _write(str(root / "front.py"), "import numba\nfrom ._kernels import f\nX = 3\n")
    _numba_cache.refresh(str(root))
    assert cache.exists()


def test_editing_a_kernel_dependency_drops_the_cache(tmp_path):
    root = _package(tmp_path)
    _numba_cache.refresh(str(root))
    cache = _compiled(root)
    _numba_cache.refresh(str(root))
    assert cache.exists()
    _write(str(root / "sub" / "_helper.py"), "H = 2\n")
    _numba_cache.refresh(str(root))
    assert not cache.exists()


def test_editing_one_kernel_module_keeps_the_cache_of_modules_not_importing_it(tmp_path):
    root = _package(tmp_path)
    _write(str(root / "_other.py"), "from numba import njit\n\n@njit(cache=True)\ndef g(x):\n"
           "    return x\n")
    _numba_cache.refresh(str(root))
    mine = _compiled(root)
    other = root / "__pycache__" / "_other.g-3.py311.nbi"
    _write(str(other), "compiled")
    _write(str(root / "_shared.py"), "K = 5\n")  # imported by _kernels only
    _numba_cache.refresh(str(root))
    assert not mine.exists()
    assert other.exists()
    _write(str(root / "_other.py"), "from numba import njit\n\n@njit(cache=True)\ndef g(x):\n"
           "    return -x\n")
    mine = _compiled(root)
    _numba_cache.refresh(str(root))
    assert not other.exists()
    assert mine.exists()


def _wait_policy(env):
    import subprocess
    import sys

    code = "import os, gradmesh; print(os.environ.get('OMP_WAIT_POLICY'))"
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_importing_gradmesh_makes_idle_openmp_threads_sleep():
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    assert _wait_policy(env) == "PASSIVE"


def test_a_wait_policy_the_user_set_is_kept():
    assert _wait_policy({**os.environ, "OMP_WAIT_POLICY": "ACTIVE"}) == "ACTIVE"


def test_a_user_cache_directory_is_refreshed_and_checked_instead(tmp_path, monkeypatch):
    # NUMBA_CACHE_DIR moves numba's cache out of __pycache__: stale kernels
    # there must be dropped, and ``cold`` must look there.
    from numba.core.caching import UserProvidedCacheLocator

    root = _package(tmp_path)
    user = tmp_path / "user-cache"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(user))
    where = user / UserProvidedCacheLocator.get_suitable_cache_subpath(str(root / "_kernels.py"))
    assert _numba_cache.cache_dir(str(root)) == str(where)
    _numba_cache.refresh(str(root))
    assert _numba_cache.cold(str(root), ["_kernels"])
    cache = where / "_kernels.f-5.py311.nbi"
    _write(str(cache), "compiled")
    assert not _numba_cache.cold(str(root), ["_kernels"])
    _numba_cache.refresh(str(root))
    assert cache.exists()
    _write(str(root / "_shared.py"), "K = 3\n")
    _numba_cache.refresh(str(root))
    assert not cache.exists()
    assert not (root / "__pycache__").exists()
