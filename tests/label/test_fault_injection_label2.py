"""Fault injection, the labelling tool (issue 24, second part), over real HTTP against a real
uvicorn server on 127.0.0.1 and real folders:

* a link inside DIR named like a frame, to a file outside DIR, is never served (403);
* a file named ``_RGB.png`` that is no PNG is never served as ``image/png``;
* a deeply nested JSON body is a 400, not a RecursionError's bare 500;
* a read-only folder (a read-only bind mount, else an immutable directory) and a full disk
  (a full tmpfs; and, where mounts are not allowed, a file-size limit on the server's
  process) give a JSON 403/507 that names the file, and the server says at start-up when it
  cannot write DIR;
* ``Host`` and ``Origin`` headers of another site (DNS rebinding) are refused with 403.

Each fault has its control beside it (the same request, clean, answers 200), and "nothing
was written" is the folder's bytes and mtimes compared.
"""

from __future__ import annotations

import contextlib
import http.client
import json
import shutil
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from urllib.parse import urlsplit

import cv2
import numpy as np
import pytest

pytestmark = pytest.mark.fault

G = {"x": 200.0, "y": 150.0, "angle": 0.5, "opening": 40.0, "jaw": 20.0}
PUT = {"grasps": [{**G, "origin": "drawn"}], "rejected": []}
SECRET = b"the secret outside DIR: 8c1f5e"


def request(base, path, method="GET", body=None, headers=None, host=None):
    """(status, headers, JSON or raw bytes) of one request, with the ``Host`` header set by
    hand when ``host`` is given."""
    u = urlsplit(base)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=60)
    try:
        data = body if isinstance(body, bytes) or body is None else json.dumps(body).encode()
        hdrs = {"Content-Type": "application/json", **(headers or {})}
        if host is not None:
            hdrs["Host"] = host
        conn.request(method, path, body=data, headers=hdrs)
        r = conn.getresponse()
        raw = r.read()
        kind = r.getheader("Content-Type", "")
        return r.status, kind, (json.loads(raw or b"{}") if "json" in kind else raw)
    finally:
        conn.close()


# ------------------------------------------------------------------------------- links


@pytest.fixture
def secret(tmp_path):
    path = tmp_path / "outside" / "secret.png"
    path.parent.mkdir()
    path.write_bytes(SECRET)
    return path


def test_a_link_to_a_file_outside_dir_is_not_served(frames_dir, serve, secret, snapshot):
    """The issue's reproduction: DIR/frame_000004_RGB.png → a secret outside DIR."""
    (frames_dir / "frame_000004_RGB.png").symlink_to(secret)
    base, _ = serve(frames_dir)
    status, _, out = request(base, "/api/frames")
    assert status == 200 and out["total"] == 4
    listed = {f["name"]: f for f in out["frames"]}
    assert "outside" in listed["frame_000004"]["refused"]  # the page can say why
    before = snapshot(frames_dir)
    for i in range(4):
        for path in (f"/api/frames/{i}/rgb.png", f"/api/frames/{i}",
                     f"/api/frames/{i}/suggestions"):
            status, kind, body = request(base, path)
            assert SECRET not in (body if isinstance(body, bytes) else
                                  json.dumps(body).encode())
            if i < 3:  # control: the real frames are served
                assert status == 200, (path, body)
            else:
                assert status == 403 and "json" in kind, (path, status, body)
                assert "frame_000004_RGB.png" in body["detail"], body
                assert "outside the frame folder" in body["detail"], body
    assert request(base, "/api/frames/0/rgb.png")[1] == "image/png"
    assert request(base, "/api/frames/3/grasps", "PUT", PUT)[0] == 403
    assert snapshot(frames_dir) == before


def test_a_link_made_while_serving_is_refused_by_name(frames_dir, serve, secret, snapshot):
    """A frame file replaced by a link to outside DIR after start-up: 403 on every endpoint
    that reads it, naming the file; nothing written."""
    base, _ = serve(frames_dir)
    assert request(base, "/api/frames/1/rgb.png")[0] == 200  # control, before the link
    rgb = frames_dir / "frame_000001_RGB.png"
    rgb.unlink()
    rgb.symlink_to(secret)
    before = snapshot(frames_dir)
    for path, method in (("/api/frames/1/rgb.png", "GET"), ("/api/frames/1", "GET"),
                         ("/api/frames/1/depth.png", "GET"),
                         ("/api/frames/1/grasps", "PUT"), ("/api/frames/1/grasps", "DELETE")):
        status, kind, out = request(base, path, method, PUT if method == "PUT" else None)
        assert status == 403 and "json" in kind, (path, status, out)
        assert "frame_000001_RGB.png" in out["detail"] and "outside" in out["detail"]
        assert SECRET.decode() not in out["detail"]
    assert snapshot(frames_dir) == before
    assert request(base, "/api/frames/0/rgb.png")[0] == 200  # the others still work


@pytest.mark.parametrize("name", ["frame_000001_grasps.txt", "frame_000001_labels.json",
                                  "frame_000001_depth.png", "frame_000001_camera.json",
                                  "camera.json"])
def test_links_of_a_frames_other_files_to_outside_are_refused(frames_dir, serve, tmp_path,
                                                              name):
    outside = tmp_path / "outside.txt"
    outside.write_bytes(b"10;10;0;8;4\n" if name.endswith(".txt") else b"{}")
    target = frames_dir / name
    if name.endswith("depth.png"):  # a real depth image, outside
        shutil.copy(target, outside)
    target.unlink(missing_ok=True)
    target.symlink_to(outside)
    base, _ = serve(frames_dir)
    assert request(base, "/api/frames")[0] == 200
    status, _, out = request(base, "/api/frames/1")
    assert status == 403 and name in out["detail"], out
    status, _, out = request(base, "/api/frames/1/depth.png")
    assert status == 403 and name in out["detail"], out
    status, _, out = request(base, "/api/frames/0")  # control (unless it shares the file)
    assert status == (403 if name == "camera.json" else 200), out


def test_a_link_inside_dir_is_served(frames_dir, serve):
    """Control: a link to a file inside DIR is fine."""
    (frames_dir / "alias_RGB.png").symlink_to(frames_dir / "frame_000000_RGB.png")
    base, _ = serve(frames_dir)
    status, _, out = request(base, "/api/frames")
    assert "alias" in [f["name"] for f in out["frames"]]
    i = [f["name"] for f in out["frames"]].index("alias")
    status, kind, body = request(base, f"/api/frames/{i}/rgb.png")
    assert status == 200 and body == (frames_dir / "frame_000000_RGB.png").read_bytes()


def test_a_linked_folder_outside_dir_is_refused(frames_dir, serve, tmp_path):
    other = tmp_path / "elsewhere"
    shutil.copytree(frames_dir, other)
    (frames_dir / "sub").symlink_to(other, target_is_directory=True)
    base, _ = serve(frames_dir)
    status, _, out = request(base, "/api/frames")
    names = [f["name"] for f in out["frames"]]
    assert status == 200 and names[:3] == ["frame_000000", "frame_000001", "frame_000002"]
    for i, name in enumerate(names):
        if name.startswith("sub/"):
            status, _, body = request(base, f"/api/frames/{i}/rgb.png")
            assert status == 403 and "outside the frame folder" in body["detail"]


# --------------------------------------------------------------------- content checks


def test_a_file_named_png_that_is_no_image_is_not_served_as_png(frames_dir, serve):
    (frames_dir / "frame_000001_RGB.png").write_bytes(b"#!/bin/sh\necho not an image\n")
    base, _ = serve(frames_dir)
    status, kind, out = request(base, "/api/frames/1/rgb.png")
    assert kind != "image/png" and status >= 400
    assert "frame_000001_RGB.png" in out["detail"] and "not an image" in out["detail"], out
    assert request(base, "/api/frames/0/rgb.png")[1] == "image/png"  # control


def test_a_jpeg_named_png_is_served_as_a_real_png(frames_dir, serve):
    rgb = frames_dir / "frame_000001_RGB.png"
    img = cv2.imread(str(rgb))
    ok, jpg = cv2.imencode(".jpg", img)
    rgb.write_bytes(jpg.tobytes())
    base, _ = serve(frames_dir)
    status, kind, body = request(base, "/api/frames/1/rgb.png")
    assert status == 200 and kind == "image/png" and body[:8] == b"\x89PNG\r\n\x1a\n"
    assert cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR).shape == img.shape


# ------------------------------------------------------------------------ nested JSON


@pytest.mark.parametrize("body", [
    b"[" * 100_000 + b"]" * 100_000,
    b'{"grasps": ' + b"[" * 5000 + b"]" * 5000 + b"}",
    b'{"grasps": [' + b'{"a": ' * 3000 + b"1" + b"}" * 3000 + b"]}",
    b"[" * 65 + b"]" * 65,
], ids=["100k-arrays", "5k-in-grasps", "3k-objects", "65-levels"])
def test_deeply_nested_json_is_a_400(frames_dir, serve, snapshot, body):
    base, _ = serve(frames_dir)
    before = snapshot(frames_dir)
    status, kind, out = request(base, "/api/frames/0/grasps", "PUT", body)
    assert status == 400 and "json" in kind, (status, out)
    assert "nests deeper than 64" in out["detail"]
    assert snapshot(frames_dir) == before
    assert request(base, "/api/frames/0/grasps", "PUT", PUT)[0] == 200  # control


# ---------------------------------------------------------------- read-only, full disk


def _run(*cmd):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=30)


@contextlib.contextmanager
def read_only(folder: Path):
    """``folder`` read-only even for root: a read-only bind mount over it, else the
    immutable attribute (chattr +i); skips when neither is possible here."""
    if _run("mount", "--bind", str(folder), str(folder)).returncode == 0:
        try:
            if _run("mount", "-o", "remount,bind,ro", str(folder)).returncode != 0:
                pytest.skip("cannot remount a bind mount read-only here")
            yield "read-only bind mount"
        finally:
            _run("umount", str(folder))
        return
    if shutil.which("chattr") and _run("chattr", "+i", str(folder)).returncode == 0:
        try:
            yield "chattr +i"
        finally:
            _run("chattr", "-i", str(folder))
        return
    pytest.skip("no way to make a folder read-only for root here (mount, chattr)")


def _writable(folder: Path) -> bool:
    try:
        (folder / ".probe").write_bytes(b"x")
    except OSError:
        return False
    (folder / ".probe").unlink()
    return True


def test_a_read_only_folder_is_refused_at_start_up(frames_dir, capsys):
    from egagrasp.cli.main import main
    from egagrasp.errors import EgaGraspError
    from egagrasp.label.app import create_app

    with read_only(frames_dir):
        assert not _writable(frames_dir)  # the harness: root cannot write it either
        with pytest.raises(EgaGraspError) as exc:
            create_app(frames_dir)
        assert str(frames_dir) in str(exc.value) and "cannot write" in str(exc.value)
        assert main(["label", str(frames_dir), "--weights", "none", "--port", "8391"]) == 2
        err = capsys.readouterr().err
        assert f"cannot write to the frame folder {frames_dir}" in err, err
        assert "Traceback" not in err
    create_app(frames_dir)  # control: writable again, it starts


def test_a_folder_made_read_only_while_serving_gives_403(frames_dir, serve, snapshot,
                                                         capfd):
    base, _ = serve(frames_dir)
    assert request(base, "/api/frames/1/grasps", "PUT", PUT)[0] == 200
    with read_only(frames_dir):
        before = snapshot(frames_dir)
        for method, body in (("PUT", PUT), ("DELETE", None)):
            status, kind, out = request(base, "/api/frames/1/grasps", method, body)
            assert status == 403 and "json" in kind, (method, status, out)
            assert "frame_000001_grasps.txt" in out["detail"], out
            assert "cannot write" in out["detail"] or "cannot remove" in out["detail"]
        assert snapshot(frames_dir) == before
        assert request(base, "/api/frames/1")[0] == 200  # reading still works
    assert "Traceback" not in capfd.readouterr().err
    assert request(base, "/api/frames/1/grasps", "PUT", PUT)[0] == 200  # control


@pytest.fixture
def small_disk(tmp_path):
    """A 4 MiB tmpfs mounted for the test (skips where mounting is not allowed)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if _run("mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    yield mnt
    _run("umount", str(mnt))


def _fill(folder: Path) -> None:
    """Write a filler file until the file system is full (ENOSPC)."""
    with open(folder / "filler", "wb") as f:
        try:
            while True:
                f.write(b"\0" * 65536)
                f.flush()
        except OSError:
            pass
    with pytest.raises(OSError):  # the harness: it is full
        (folder / ".probe").write_bytes(b"x" * 8192)
    (folder / ".probe").unlink(missing_ok=True)


def test_a_full_disk_gives_507_naming_the_file(frames_dir, serve, snapshot, small_disk,
                                              capfd):
    dst = small_disk / "frames"
    shutil.copytree(frames_dir, dst)
    base, _ = serve(dst)
    assert request(base, "/api/frames/2/grasps", "PUT", PUT)[0] == 200  # control
    _fill(small_disk)
    before = snapshot(dst)
    big = {"grasps": [{**G, "x": float(x), "origin": "drawn"} for x in range(10, 400)],
           "rejected": [G] * 400}
    status, kind, out = request(base, "/api/frames/1/grasps", "PUT", big)
    assert status == 507 and "json" in kind, (status, out)
    assert "frame_000001_grasps.txt" in out["detail"] and "No space" in out["detail"], out
    assert snapshot(dst) == before
    assert not list(dst.glob(".*.tmp"))
    assert "Traceback" not in capfd.readouterr().err


def test_a_full_disk_is_refused_at_start_up(frames_dir, small_disk):
    from egagrasp.errors import EgaGraspError
    from egagrasp.label.app import create_app

    dst = small_disk / "frames"
    shutil.copytree(frames_dir, dst)
    _fill(small_disk)
    with pytest.raises(EgaGraspError) as exc:
        create_app(dst)
    assert f"cannot write to the frame folder {dst}" in str(exc.value)
    assert "No space" in str(exc.value)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def cli_server(*argv, fsize=None):
    """``egagrasp label ARGV`` in a real subprocess on a free port (its files limited to
    ``fsize`` bytes); yields (base url, stderr lines read so far: filled on exit)."""
    port = _free_port()
    code = textwrap.dedent(f"""
        import resource, sys
        if {fsize!r} is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, ({fsize!r}, {fsize!r}))
        from egagrasp.cli.main import main
        sys.exit(main(["label", *{list(argv)!r}, "--weights", "none", "--port", "{port}"]))
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(600):
            try:
                request(base, "/api/frames")
                break
            except OSError:
                if proc.poll() is not None:
                    pytest.fail(f"egagrasp label exited: {proc.communicate()[1][-3000:]}")
                time.sleep(0.1)
        yield base, err
    finally:
        proc.terminate()
        err.append(proc.communicate(timeout=30)[1])


def test_a_file_size_limit_gives_507_from_the_cli_server(frames_dir, snapshot):
    """Anywhere (no mount needed): ``egagrasp label`` in a process whose files may not grow
    past 64 bytes (RLIMIT_FSIZE: the write fails with EFBIG, as on a full quota); a label
    line is shorter, its sidecar longer."""
    before = snapshot(frames_dir)
    with cli_server(str(frames_dir), fsize=64) as (base, err):
        status, kind, out = request(base, "/api/frames/1/grasps", "PUT", PUT)
        assert status == 507 and "json" in kind, (status, out)
        assert "frame_000001_labels.json" in out["detail"], out
        assert "File too large" in out["detail"], out
        # the grasp file (one short line) was saved, the sidecar was not: it says so
        assert "frame_000001_grasps.txt" in out["detail"]
        assert (frames_dir / "frame_000001_grasps.txt").is_file()
        status, _, out = request(base, "/api/frames/2/grasps", "PUT", {"grasps": []})
        assert status == 507  # an empty grasp file fits; the sidecar does not
    assert "Traceback" not in err[-1], err[-1]
    after = snapshot(frames_dir)
    assert {k for k in after if after[k] != before.get(k)} == {"frame_000001_grasps.txt",
                                                               "frame_000002_grasps.txt"}


# --------------------------------------------------------------------- Host and Origin


@pytest.mark.parametrize("host,origin,status", [
    ("{h}:{p}", None, 200),
    ("localhost:{p}", None, 200),
    ("LOCALHOST:{p}", None, 200),
    ("{h}:{p}", "http://{h}:{p}", 200),
    ("localhost:{p}", "http://localhost:{p}", 200),
    ("evil.example:{p}", None, 403),
    ("evil.example", None, 403),
    ("127.0.0.1.evil.example:{p}", None, 403),
    ("localhost.evil.example:{p}", None, 403),
    ("", None, 403),
    ("{h}:{p}", "http://evil.example", 403),
    ("{h}:{p}", "http://evil.example:{p}", 403),
    ("{h}:{p}", "null", 403),
    ("{h}:{p}", "http://{h}:1", 403),
    ("{h}:{p}", "http://{h}.evil.example:{p}", 403),
    ("evil.example:{p}", "http://evil.example:{p}", 403),  # DNS rebinding proper
])
@pytest.mark.parametrize("method", ["GET", "PUT"])
def test_host_and_origin_of_another_site_are_refused(frames_dir, serve, snapshot, host,
                                                     origin, status, method):
    base, _ = serve(frames_dir)
    h, p = urlsplit(base).hostname, urlsplit(base).port
    headers = {} if origin is None else {"Origin": origin.format(h=h, p=p)}
    before = snapshot(frames_dir)
    path = "/api/frames/0" + ("/grasps" if method == "PUT" else "")
    got, kind, out = request(base, path, method, PUT if method == "PUT" else None,
                             headers, host=host.format(h=h, p=p))
    assert got == status, out
    if status == 403:
        assert "json" in kind and ("Host" in out["detail"] or "Origin" in out["detail"])
        assert snapshot(frames_dir) == before
        for page in ("/", "/api/frames", "/api/frames/0/rgb.png"):  # every endpoint
            assert request(base, page, headers=headers, host=host.format(h=h, p=p))[0] == 403


def test_the_host_given_and_wildcards(frames_dir):
    """``--host NAME`` adds NAME; a wildcard bind (0.0.0.0) accepts any IP address as Host
    but still no other name."""
    from egagrasp.label.app import ServerThread, create_app

    for hosts, ok, refused in ((("127.0.0.1", "labpc.local"), ["labpc.local"],
                                ["192.168.1.7", "evil.example"]),
                               (("0.0.0.0",), ["192.168.1.7", "[fe80::1]", "localhost"],
                                ["evil.example", "labpc.local"])):
        with ServerThread(create_app(frames_dir, hosts=hosts)) as server:
            for name in ok:
                assert request(server.url, "/api/frames", host=f"{name}:80")[0] == 200, name
            for name in refused:
                assert request(server.url, "/api/frames", host=f"{name}:80")[0] == 403, name


def test_the_cli_passes_its_host_and_allowed_names_to_the_check(frames_dir):
    with cli_server(str(frames_dir), "--host", "127.0.0.1", "--allow-host",
                    "labpc.local") as (base, err):
        port = urlsplit(base).port
        for name, status in (("labpc.local", 200), ("localhost", 200), ("127.0.0.1", 200),
                             ("evil.example", 403), ("labpc.local.evil.example", 403)):
            assert request(base, "/api/frames", host=f"{name}:{port}")[0] == status, name
    assert "Traceback" not in err[-1]
