"""data.jsonio.read_json: errors name the file, what it should hold and where the syntax broke."""

import pytest

from data.jsonio import read_json


def test_reads_any_json_value(tmp_path):
    (tmp_path / "a.json").write_text('{"x": [1, 2.5, null, "\\u00e9"]}')
    assert read_json(tmp_path / "a.json", "thing") == {"x": [1, 2.5, None, "é"]}
    (tmp_path / "b.json").write_text("[1, 2]")
    assert read_json(str(tmp_path / "b.json"), "thing") == [1, 2]


def test_a_missing_file_names_the_file_and_what_it_should_be(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"^scene spec not found: .*nope\.json$"):
        read_json(tmp_path / "nope.json", "scene spec")


@pytest.mark.parametrize("text, where", [
    ('{"a": 1,\n "b": }', "line 2, column 7"),
    ("", "line 1, column 1"),
    ('{"a": 1}\n{"b": 2}', "line 2, column 1"),  # two objects: extra data
])
def test_a_syntax_error_names_the_file_what_and_the_position(tmp_path, text, where):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ValueError, match="bad.json: not valid JSON") as info:
        read_json(path, "object database index")
    assert "(object database index)" in str(info.value) and where in str(info.value)


def test_a_binary_file_is_a_value_error_not_a_unicode_crash(tmp_path):
    path = tmp_path / "meta.json"
    path.write_bytes(b'{"a": "\xff\xfe"}')
    with pytest.raises(ValueError, match=r"meta.json: not valid JSON \(frame sidecar\): not UTF-8 text \(byte 7\)"):
        read_json(path, "frame sidecar")


def test_a_folder_is_an_os_error_naming_it(tmp_path):
    (tmp_path / "sub").mkdir()
    with pytest.raises(OSError, match="sub"):
        read_json(tmp_path / "sub", "thing")
