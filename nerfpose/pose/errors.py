"""The one error type of the pose stage's user-facing inputs."""


class PoseInputError(ValueError):
    """Bad user input to the pose stage (detections, checkpoints, dataset splits).

    The message is one line naming the file, field or object and what was expected; the CLI
    prints it and exits with code 2 before anything is written.
    """
