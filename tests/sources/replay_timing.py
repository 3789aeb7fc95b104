"""How late the replay may fall behind before it skips frames, for the tests that count every frame sent."""

#: Tests that count the frames sent, where skipping late frames is not the point, send every frame however late:
#: a stall in the test's process (a server may run in it) must not turn into skipped frames. The skip-late policy
#: has its own test in test_replay_and_bridge.py.
NEVER_SKIP_S = 60.0
