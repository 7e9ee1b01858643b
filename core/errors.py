"""One base class for every error a user can cause; the CLI prints it as one line, exit code 2."""


class RoboartError(Exception):
    """A user-caused error (bad input, missing file or extra). The message is the whole story."""
