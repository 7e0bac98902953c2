"""augmap in Foxglove: live WebSocket server and MCAP recordings of the same channels.

- :mod:`augmap.viewer.messages`: pure builders of Foxglove messages from arrays and session values;
- :mod:`augmap.viewer.channels`: the topics, and a publisher that follows a session;
- :mod:`augmap.viewer.record`: MCAP files (``augmap demo``, ``augmap slam --mcap``,
  ``augmap serve --record``);
- :mod:`augmap.viewer.live`: the SDK's WebSocket server next to ``augmap serve --foxglove``.
"""
