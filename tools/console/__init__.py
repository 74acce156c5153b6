"""The operator's console: ``roverctl console`` (server.py) and its static page."""
