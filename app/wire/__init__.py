"""The WebSocket contract shared by the service and its clients (bridges, replay, the demo feed, tests).

It sits below both: it imports only `app.core` and the angle contract (`app.operator.angles`), so a client of
the socket never imports the service to speak to it.
"""
