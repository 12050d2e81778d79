"""`pedsnn convert --ray` on the session's real local Ray runtime: byte-identical events and PNGs
to a local conversion, and a rerun skips finished sequences."""

import pytest
from helpers import run_convert
from test_convert_resume import mtimes, videos

pytest.importorskip("ray")


def test_ray_conversion_equals_local_and_resumes(ray_runtime, tmp_path, capsys):
    src = videos(tmp_path / "in", 3)
    assert run_convert(capsys, src, tmp_path / "local")[0] == 0
    rc, stdout, err = run_convert(capsys, src, tmp_path / "ray", "--ray")
    assert rc == 0, err
    assert "converted 3 sequence(s)" in stdout
    for k in range(3):
        a, b = tmp_path / "local" / f"clip{k}", tmp_path / "ray" / f"clip{k}"
        names = sorted(p.name for p in a.iterdir() if p.suffix in (".h5", ".png"))
        assert len(names) > 2 and names == sorted(p.name for p in b.iterdir() if p.suffix in (".h5", ".png"))
        for n in names:
            assert (a / n).read_bytes() == (b / n).read_bytes(), n

    # a run that lost a sequence (as a killed one would) converts only that one again
    before = mtimes(tmp_path / "ray")
    (tmp_path / "ray" / "clip1" / "manifest.json").unlink()
    import shutil
    shutil.rmtree(tmp_path / "ray" / "clip1")
    rc, stdout, err = run_convert(capsys, src, tmp_path / "ray", "--ray")
    assert rc == 0, err
    assert "2 of 3 sequences already converted" in stdout and "converted 1 sequence(s)" in stdout
    after = mtimes(tmp_path / "ray")
    assert after["clip0"] == before["clip0"] and after["clip2"] == before["clip2"] and "clip1" in after
