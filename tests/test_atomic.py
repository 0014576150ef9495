"""m3l.atomic: the bytes of a write are those of a direct one, and no temp file is left behind."""

from __future__ import annotations

import pytest
from matplotlib.figure import Figure

from m3l.atomic import atomic_path, atomic_save_figure, atomic_write_text


def _figure() -> Figure:
    fig = Figure(figsize=(2, 2))
    fig.subplots().plot([0, 1, 2], [1, 0, 1])
    return fig


@pytest.mark.parametrize("suffix,kwargs", [(".pdf", {"metadata": {"CreationDate": None}}),
                                           (".png", {"dpi": 50})])
def test_a_saved_figure_has_the_bytes_of_savefig(tmp_path, suffix, kwargs):
    fig = _figure()
    direct, atomic = tmp_path / f"direct{suffix}", tmp_path / f"atomic{suffix}"
    fig.savefig(direct, **kwargs)  # the format from the suffix, as atomic_save_figure infers it
    atomic_save_figure(fig, atomic, **kwargs)
    assert atomic.read_bytes() == direct.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([direct.name, atomic.name])


def test_a_failed_write_keeps_the_old_file_and_no_temp_file(tmp_path):
    path = tmp_path / "claims.md"
    atomic_write_text(path, "old\n")

    class Broken:
        def savefig(self, f, **kwargs):
            f.write(b"half")
            raise RuntimeError("renderer died")

    with pytest.raises(RuntimeError):
        atomic_save_figure(Broken(), path)
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["claims.md"]


def test_a_named_temp_file_lands_only_when_its_writer_finishes(tmp_path):
    """Writers that need a file name (ffmpeg for the videos) write the temp path; a writer that
    dies leaves the previous file and no temp file."""
    path = tmp_path / "step_5" / "train_ep0.mp4"
    path.parent.mkdir()
    with atomic_path(path, suffix=".mp4") as tmp:
        assert tmp.parent == path.parent and tmp.suffix == ".mp4" and tmp != path
        tmp.write_bytes(b"first")
    assert path.read_bytes() == b"first"
    with pytest.raises(RuntimeError), atomic_path(path, suffix=".mp4") as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("ffmpeg died")
    assert path.read_bytes() == b"first"
    assert [p.name for p in path.parent.iterdir()] == ["train_ep0.mp4"]
