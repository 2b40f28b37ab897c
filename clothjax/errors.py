"""One-line messages from the library's and JAX's exceptions (for the CLI and for
records of failed tasks)."""


def error_message(exc: BaseException) -> str:
    """One line saying what went wrong, from an exception of the library or of JAX."""
    text = str(exc)
    for line in text.splitlines():
        line = line.strip()
        if line.startswith(("settle ", "simulate ", "equinox.EquinoxRuntimeError: ")):
            return line.removeprefix("equinox.EquinoxRuntimeError: ")
    first = next((line.strip() for line in text.splitlines() if line.strip()), type(exc).__name__)
    return first
