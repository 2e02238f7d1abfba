"""The one error of a SITL run."""


class SitlError(RuntimeError):
    """A SITL run failed; the message names the process and its log."""
