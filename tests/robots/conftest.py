"""Every test that drives the fake xArm SDK is also a conformance check against the real one.

Why: the fake (fake_xarm_api.py) is what most SDK-backend tests run on; if the backend called it in a
way the real ``XArmAPI`` does not accept (a misspelt keyword, a method that does not exist), those
tests would pass and the arm would not work. After each test, every call the fakes received must bind
to the real signature (:func:`fake_xarm_api.calls_not_matching_the_real_sdk`). Without the SDK
installed (it is in the dev extra) the check is left to test_xarm_sdk_real_api.py, which then skips.
"""

from __future__ import annotations

import importlib.util

import pytest

from tests.robots.fake_xarm_api import FakeXArmAPI, calls_not_matching_the_real_sdk


@pytest.fixture(autouse=True)
def _fake_sdk_calls_bind_to_the_real_sdk():
    before = set(map(id, FakeXArmAPI.instances))
    yield
    if importlib.util.find_spec("xarm") is None:
        return
    problems = [
        problem
        for api in FakeXArmAPI.instances
        if id(api) not in before
        for problem in calls_not_matching_the_real_sdk(api.received)
    ]
    if problems:
        pytest.fail(
            "the backend called the fake xArm SDK in ways the real XArmAPI rejects:\n" + "\n".join(problems)
        )
