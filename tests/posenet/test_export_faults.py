"""Unreadable model files are errors that name the file, whatever torch raises."""

import pytest

from posenet.export import load_bundle, read_torch_file


def test_an_empty_model_file_is_named_not_an_index_error(tmp_path):
    empty = tmp_path / "model.pt"
    empty.write_bytes(b"")
    for reader in (read_torch_file, load_bundle):
        with pytest.raises(ValueError, match=r"model.pt: the file is empty \(0 bytes\)"):
            reader(empty)


def test_a_truncated_model_file_is_named(tmp_path):
    cut = tmp_path / "cut.pt"
    cut.write_bytes(b"\x80\x02")  # a pickle cut after its header: torch raises an error without a message
    with pytest.raises(ValueError, match=r"cut.pt: cannot be read with torch.load"):
        read_torch_file(cut)
