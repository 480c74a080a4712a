"""meshmark.report: the self-contained HTML report (checked in a real headless browser),
the embed preview and the embed distortion."""

from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

import meshmark
from meshmark.errors import MeshmarkError
from meshmark.report import (
    embed_distortion,
    file_sha256,
    render_preview,
    soft_readings,
    write_report,
)

from .conftest import grid_mesh

PIL = pytest.importorskip("PIL.Image")


def _rotation(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


@pytest.fixture(scope="module")
def report_case(tmp_path_factory):
    """A real embed + verify on a small mesh, and the report written from it."""
    folder = tmp_path_factory.mktemp("report")
    V, F = grid_mesh(40)
    V_w, key = meshmark.embed(V, F, seed=918273645501, message="ACME <b>&</b> co", band=0.3)
    key_path = key.save(folder / "key.json")
    rng = np.random.default_rng(4)
    suspect = 2.5 * V_w @ _rotation(0.6).T + [1.0, -2.0, 0.5]
    suspect += 1e-4 * rng.standard_normal(suspect.shape)
    res = meshmark.verify(V, F, suspect, F, key)
    sr = soft_readings(V, F, suspect, F, key)
    (folder / "original.bin").write_bytes(V.tobytes())
    (folder / "suspect.bin").write_bytes(suspect.tobytes())
    info = write_report(
        folder / "report.html", result=res.to_dict(), V_original=V, F_original=F,
        V_suspect_registered=sr["V_registered"], F_suspect=sr["F_registered"],
        displacement=np.linalg.norm(V_w - V, axis=1), responses=res.responses,
        soft_bits=sr["soft"], watermark=key.watermark,
        hashes={"original": file_sha256(folder / "original.bin"),
                "suspect": file_sha256(folder / "suspect.bin"),
                "key": file_sha256(key_path)},
        key_digest=key.to_dict()["digest"],
        parameters={"scheme": key.scheme, "bits": key.bits, "strength": key.strength,
                    "patch size": key.patch_size, "band": key.band},
        registration=sr["registration"],
        files={"original": "original.bin", "suspect": "suspect.bin", "key": "key.json"})
    return {"folder": folder, "info": info, "res": res, "sr": sr, "key": key,
            "html": (folder / "report.html").read_text(encoding="utf-8")}


def test_soft_readings_are_what_verify_read(report_case):
    res, sr = report_case["res"], report_case["sr"]
    assert res.present
    assert np.array_equal(np.where(sr["soft"] >= 0, 1, -1), res.extracted)
    reg = sr["registration"]
    assert reg["scale"] == pytest.approx(2.5, rel=1e-3)
    assert reg["rotation_deg"] == pytest.approx(np.degrees(0.6), abs=0.1)


def test_report_is_self_contained_and_escaped(report_case):
    html, info = report_case["html"], report_case["info"]
    assert info["images"] == 4
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", html, re.I)
    assert "url(" not in html and "@import" not in html
    srcs = re.findall(r"<img[^>]*\bsrc=\"([^\"]*)\"", html)
    assert len(srcs) == 4
    for src in srcs:
        assert src.startswith("data:image/png;base64,")
        img = PIL.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1], validate=True)))
        assert img.format == "PNG" and img.size[0] > 300
    # the decoded message comes from an untrusted file: escaped, never markup
    assert "ACME &lt;b&gt;&amp;&lt;/b&gt; co" in html and "<b>&</b>" not in html
    assert "IS present" in html
    key = report_case["key"]
    assert key.to_dict()["digest"] in html and str(key.seed) not in html  # seed is secret
    assert file_sha256(report_case["folder"] / "key.json") in html


def test_report_refuses_overwrite_and_bad_displacement(report_case, tmp_path):
    res = report_case["res"]
    V, F = grid_mesh(40)
    with pytest.raises(MeshmarkError, match="exists"):
        write_report(report_case["folder"] / "report.html", result=res.to_dict(),
                     V_original=V, F_original=F)
    with pytest.raises(MeshmarkError, match="displacement"):
        write_report(tmp_path / "r.html", result=res.to_dict(), V_original=V, F_original=F,
                     displacement=np.zeros(3))
    # an absent verdict with nothing but the result still makes a readable report
    info = write_report(tmp_path / "absent.html", V_original=V, F_original=F,
                        result={**res.to_dict(), "present": False,
                                "false_positive_probability": 0.31})
    text = (tmp_path / "absent.html").read_text()
    assert "NOT found" in text and "not small enough" in text and info["images"] == 1


def _chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("chromium is not installed (apt-get install chromium); the browser "
                    "check of the report needs it")
    return exe


def test_report_renders_in_headless_chromium(report_case, tmp_path):
    exe = _chromium()
    page = (report_case["folder"] / "report.html").as_uri()
    shot = tmp_path / "shot.png"
    common = [exe, "--headless", "--no-sandbox", "--disable-gpu",
              f"--user-data-dir={tmp_path / 'profile'}"]
    subprocess.run([*common, f"--screenshot={shot}", "--window-size=1200,1600", page],
                   check=True, capture_output=True, timeout=120)
    img = np.asarray(PIL.open(shot).convert("RGB"), dtype=np.float64)
    assert img.shape == (1600, 1200, 3)
    assert img.std() > 20          # not blank (a white page has std 0)
    # the page's own script marks <body> once every image has decoded
    dom = subprocess.run([*common, "--virtual-time-budget=5000", "--dump-dom", page],
                         check=True, capture_output=True, timeout=120, text=True).stdout
    body = re.search(r"<body[^>]*>", dom).group(0)
    assert 'data-images-ok="true"' in body and 'data-images-count="4"' in body


def test_preview_and_distortion(cow, tmp_path):
    V, F = cow
    V_w, _ = meshmark.embed(V, F, seed=2)
    d = np.linalg.norm(V_w - V, axis=1)
    out = render_preview(tmp_path / "preview.png", V, F, d)
    img = PIL.open(out)
    assert img.format == "PNG" and img.size[0] > 500
    assert np.asarray(img.convert("L")).std() > 10
    with pytest.raises(MeshmarkError):
        render_preview(tmp_path / "bad.png", V, F, d[:-1])
    dist = embed_distortion(V, V_w, F)
    assert 0 < dist["mrms_percent"] < 0.1
    assert dist["hausdorff_percent"] <= dist["max_displacement_percent"] + 1e-12
    assert 0 < dist["msdm2"] < 1
    same = embed_distortion(V, V, F, msdm2=False)
    assert same["mrms_percent"] == 0 and same["msdm2"] is None
    distance = pytest.importorskip("meshlab_filters.distance")
    ref = distance.mrms(V, F, V_w, F)        # pymeshlab's Hausdorff filter, same samples
    assert dist["mrms_percent"] == pytest.approx(ref, rel=0.02)


def test_import_meshmark_needs_no_report_or_gltf_libraries():
    code = ("import sys, meshmark, meshmark.report, meshmark.formats, meshmark.usecases_gltf, "
            "meshmark.welding; "
            "bad = [m for m in ('jinja2', 'matplotlib', 'pygltflib') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_large_meshes_are_drawn_as_points(monkeypatch, tmp_path):
    from meshmark.report import figures

    monkeypatch.setattr(figures, "MAX_DRAWN_FACES", 10)
    V, F = grid_mesh(12)
    out = render_preview(tmp_path / "p.png", V, F, np.linalg.norm(V, axis=1))
    assert np.asarray(PIL.open(out).convert("L")).std() > 10


def test_report_from_verify_hashes_files_and_shows_key_parameters(tmp_path):
    from meshmark.report import report_from_verify

    V, F = grid_mesh(30)
    V_w, key = meshmark.embed(V, F, seed=123456789012, bits=16, band=0.3)
    key_path = key.save(tmp_path / "k.json")
    (tmp_path / "o.bin").write_bytes(V.tobytes())
    res = meshmark.verify(V, F, V_w, F, key)
    info = report_from_verify(tmp_path / "r.html", V_original=V, F_original=F,
                              V_suspect=V_w, F_suspect=F, key=key, result=res, V_marked=V_w,
                              files={"original": tmp_path / "o.bin", "key": key_path,
                                     "suspect": tmp_path / "absent.bin"})
    html = (tmp_path / "r.html").read_text()
    assert info["images"] == 4 and "IS present" in html
    assert file_sha256(key_path) in html and file_sha256(tmp_path / "o.bin") in html
    assert "patch size" in html and "123456789012" not in html
