"""Finding and fetching the measured data sets (lpvff.data.datasets).

The fetch is tested for real: pooch downloads the robot runs from a web server on the loopback
interface that serves them under the source repository's paths, and checks their md5 sums.
"""
import functools
import http.server
import os
import shutil
import threading
from pathlib import Path

import pytest

from lpvff.data import datasets
from lpvff.errors import DataError

MIRROR = datasets._mirror("robot")


def need_mirror():
    if not all((MIRROR / f).is_file() for f, _, _ in datasets.ROBOT_FILES.values()):
        msg = "robot recordings not beside the repository (shared/data/robot)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)


@pytest.fixture
def isolated(monkeypatch, tmp_path):
    """No environment variable, an empty cache, and the mirror out of reach."""
    for var in ("LPVFF_EMPS_DIR", "LPVFF_ROBOT_DATA", "LPVFF_DATA", "LPVFF_ROBOT_URL",
                "LPVFF_OFFLINE"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("LPVFF_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(datasets, "_mirror", lambda name: tmp_path / "no-mirror" / name)
    monkeypatch.setattr(datasets.Path, "home", classmethod(lambda cls: tmp_path / "home"))
    return tmp_path


def _copy_runs(folder: Path, names=None):
    folder.mkdir(parents=True, exist_ok=True)
    for run, (fname, _, _) in datasets.ROBOT_FILES.items():
        shutil.copy(MIRROR / fname, folder / (names or {}).get(run, fname))
    return folder


def test_robot_found_in_the_order_documented(isolated, monkeypatch):
    need_mirror()
    a = _copy_runs(isolated / "a")
    b = _copy_runs(isolated / "b")
    monkeypatch.setenv("LPVFF_ROBOT_DATA", str(a))
    assert datasets.robot_paths(fetch=False)["B"] == a / "run_B.mat"
    # an explicit folder wins over the environment variable
    assert datasets.robot_paths(b, fetch=False)["C"] == b / "run_C.mat"
    monkeypatch.delenv("LPVFF_ROBOT_DATA")
    monkeypatch.setenv("LPVFF_DATA", str(isolated))
    (isolated / "robot").symlink_to(a)
    assert datasets.robot_path("A") == isolated / "robot" / "run_A.mat"


def test_a_damaged_file_is_refused_by_its_md5(isolated):
    need_mirror()
    a = _copy_runs(isolated / "a")
    with open(a / "run_B.mat", "r+b") as f:
        f.seek(1000)
        byte = f.read(1)
        f.seek(1000)
        f.write(bytes([byte[0] ^ 0xFF]))
    with pytest.raises(DataError) as err:
        datasets.robot_paths(a, fetch=False)
    msg = str(err.value)
    assert "\n" not in msg and "run B" in msg and "md5" in msg


def test_nothing_reachable_is_one_line_naming_the_source(isolated, monkeypatch):
    monkeypatch.setenv("LPVFF_OFFLINE", "1")
    for name, call in (("robot", datasets.robot_paths), ("emps", datasets.emps_paths)):
        with pytest.raises(DataError) as err:
            call()
        msg = str(err.value)
        assert "\n" not in msg and msg.startswith(f"{name} data not found")
        assert datasets._ENV[name] in msg
    assert "JonasWeigand/Robot_Identification" in datasets.describe("robot")
    with pytest.raises(DataError):
        datasets.robot_path("D")


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture
def server(isolated):
    """A loopback web server holding the runs under the source repository's paths."""
    root = isolated / "www"
    for run, (fname, source_path, _) in datasets.ROBOT_FILES.items():
        target = root / source_path
        target.parent.mkdir(parents=True, exist_ok=True)
        if MIRROR.joinpath(fname).is_file():
            shutil.copy(MIRROR / fname, target)
    httpd = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(_Quiet, directory=str(root)))
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield root, f"http://127.0.0.1:{httpd.server_address[1]}/"
    httpd.shutdown()
    httpd.server_close()


def test_fetch_downloads_and_checks_every_run(server, monkeypatch):
    pytest.importorskip("pooch")
    need_mirror()
    root, url = server
    monkeypatch.setenv("LPVFF_ROBOT_URL", url)
    paths = datasets.robot_paths()
    cache = Path(os.environ["LPVFF_CACHE"]) / "robot"
    for run, (fname, _, md5) in datasets.ROBOT_FILES.items():
        assert paths[run] == cache / fname
        assert datasets._md5(paths[run]) == md5
    # a second call finds the cache and needs no server
    shutil.rmtree(root)
    assert datasets.robot_paths() == paths


def test_fetch_of_a_changed_file_or_a_missing_one_is_one_line(server, monkeypatch):
    pytest.importorskip("pooch")
    need_mirror()
    root, url = server
    monkeypatch.setenv("LPVFF_ROBOT_URL", url)
    changed = root / datasets.ROBOT_FILES["A"][1]
    changed.write_bytes(changed.read_bytes()[:-10])
    with pytest.raises(DataError) as err:
        datasets.robot_paths()
    assert "\n" not in str(err.value) and "run A" in str(err.value)
    changed.unlink()
    with pytest.raises(DataError) as err:
        datasets.robot_paths()
    assert "\n" not in str(err.value) and "404" in str(err.value)
