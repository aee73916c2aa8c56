"""The run's document signatures (arm_interface.command_auth): a scenario, description or
diagnostics message verifies only for the run's document key and the topic it was signed for,
and any change to its content breaks it."""
import json

import pytest

from arm_interface import command_auth

RUN_KEY = "ab" * 32


def test_a_signed_json_document_verifies_for_its_key_and_topic_only():
    key = command_auth.document_key(RUN_KEY)
    document = {"scenario": "bending", "duration": 120.0, "n_nodes": 80}
    text = command_auth.sign_json(key, "/arm/scenario", document)
    assert json.loads(text)["scenario"] == "bending"
    assert command_auth.verify_json(key, "/arm/scenario", text)
    # key order does not matter (canonical JSON), a change of any value does
    reordered = json.dumps(dict(reversed(list(json.loads(text).items()))))
    assert command_auth.verify_json(key, "/arm/scenario", reordered)
    tampered = json.loads(text)
    tampered["scenario"] = "torsion"
    assert not command_auth.verify_json(key, "/arm/scenario", json.dumps(tampered))
    assert not command_auth.verify_json(key, "/arm/description", text)  # another topic
    other = command_auth.document_key("cd" * 32)
    assert not command_auth.verify_json(other, "/arm/scenario", text)  # another run
    assert not command_auth.verify_json(key, "/arm/scenario", json.dumps(document))  # unsigned
    assert not command_auth.verify_json(key, "/arm/scenario", "not json")
    assert not command_auth.verify_json(key, "/arm/scenario", "[1, 2]")


def test_the_document_key_is_not_a_segment_key():
    documents = command_auth.document_key(RUN_KEY)
    assert all(documents != command_auth.segment_key(RUN_KEY, k) for k in range(1, 9))


@pytest.mark.parametrize("field", range(5))
def test_a_diagnostics_tag_covers_every_field_of_every_status(field):
    key = command_auth.document_key(RUN_KEY)
    status = [2, "soft_arm/simulator", "finished", "cosserat_sim", (("steps", "10"),)]
    base = command_auth.diagnostics_tag(key, 1_000_000_000, [tuple(status)])
    changed = list(status)
    changed[field] = 1 if field == 0 else ((("steps", "11"),) if field == 4 else "x")
    assert command_auth.diagnostics_tag(key, 1_000_000_000, [tuple(changed)]) != base
    assert command_auth.diagnostics_tag(key, 1_100_000_000, [tuple(status)]) != base  # stamp
