"""API tokens of the calibration service (graphs.service.tokens): made once, stored hashed,
looked up by digest; roles ordered viewer < submitter < admin; a damaged or foreign file is
refused and left as it is; concurrent additions all land."""

import json
import multiprocessing
import os
import stat

import pytest

from pbcal.graphs.service.tokens import (PREFIX, ROLES, TOKENS_FILE, Principal, TokenStoreError, add_token,
                                         authenticate, list_tokens, remove_token)


def test_a_token_is_returned_once_and_stored_hashed(tmp_path):
    token = add_token(tmp_path, "ana", "submitter")
    assert token.startswith(PREFIX) and len(token) == len(PREFIX) + 43
    text = (tmp_path / TOKENS_FILE).read_text()
    assert token not in text and token[len(PREFIX):] not in text
    assert stat.S_IMODE(os.stat(tmp_path / TOKENS_FILE).st_mode) == 0o600
    assert authenticate(tmp_path, token) == Principal("ana", "submitter")
    assert list_tokens(tmp_path) == [{"name": "ana", "role": "submitter", "created": json.loads(text)["tokens"][0]["created"]}]


@pytest.mark.parametrize("bad", [None, "", "pbcal_", "pbcal_wrong", "ana", PREFIX + "x" * 300, "Bearer pbcal_x"])
def test_no_wrong_or_malformed_token_authenticates(tmp_path, bad):
    add_token(tmp_path, "ana", "admin")
    assert authenticate(tmp_path, bad) is None


def test_two_tokens_are_different_users(tmp_path):
    a, b = add_token(tmp_path, "ana", "viewer"), add_token(tmp_path, "bo", "admin")
    assert a != b
    assert authenticate(tmp_path, a) == Principal("ana", "viewer")
    assert authenticate(tmp_path, b) == Principal("bo", "admin")


def test_roles_are_ordered():
    assert ROLES == ("viewer", "submitter", "admin")
    viewer, submitter, admin = (Principal("u", r) for r in ROLES)
    assert viewer.may("viewer") and not viewer.may("submitter") and not viewer.may("admin")
    assert submitter.may("viewer") and submitter.may("submitter") and not submitter.may("admin")
    assert all(admin.may(r) for r in ROLES)


@pytest.mark.parametrize("name, role, message", [
    ("ana", "root", "unknown role 'root'; use one of viewer, submitter, admin"),
    ("", "viewer", "bad user name ''"), ("../x", "viewer", "bad user name '../x'"),
    ("a" * 65, "viewer", "bad user name"), ("ana\n", "viewer", "bad user name")])
def test_bad_requests_are_refused_by_name(tmp_path, name, role, message):
    with pytest.raises(TokenStoreError, match=message.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        add_token(tmp_path, name, role)
    assert not (tmp_path / TOKENS_FILE).exists()


def test_one_token_per_name_and_removal(tmp_path):
    token = add_token(tmp_path, "ana", "viewer")
    with pytest.raises(TokenStoreError, match="user 'ana' already has a token"):
        add_token(tmp_path, "ana", "admin")
    assert authenticate(tmp_path, token) == Principal("ana", "viewer")
    remove_token(tmp_path, "ana")
    assert authenticate(tmp_path, token) is None and list_tokens(tmp_path) == []
    with pytest.raises(TokenStoreError, match="user 'ana' has no token"):
        remove_token(tmp_path, "ana")


@pytest.mark.parametrize("content", [b"", b"{not json", b"\xff\xfe", b'{"version": 2, "tokens": []}', b"[]",
                                     b'{"version": 1, "tokens": [{"name": "x", "role": "god", "sha256": "00"}]}'])
def test_a_damaged_or_foreign_file_is_refused_and_kept(tmp_path, content):
    (tmp_path / TOKENS_FILE).write_bytes(content)
    for call in (lambda: add_token(tmp_path, "ana", "viewer"), lambda: authenticate(tmp_path, PREFIX + "x" * 43),
                 lambda: list_tokens(tmp_path)):
        with pytest.raises(TokenStoreError, match=str(tmp_path / TOKENS_FILE)):
            call()
    assert (tmp_path / TOKENS_FILE).read_bytes() == content


def _add(args):
    folder, n = args
    return add_token(folder, f"user{n}", ROLES[n % 3])


def test_concurrent_additions_all_land(tmp_path):
    """10 processes add 30 tokens at once: every one stored, every one authenticates."""
    with multiprocessing.get_context("fork").Pool(10) as pool:
        tokens = pool.map(_add, [(str(tmp_path), n) for n in range(30)])
    assert len(set(tokens)) == 30
    assert sorted(t["name"] for t in list_tokens(tmp_path)) == sorted(f"user{n}" for n in range(30))
    assert all(authenticate(tmp_path, t) == Principal(f"user{n}", ROLES[n % 3]) for n, t in enumerate(tokens))
