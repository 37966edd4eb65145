"""User-facing errors. The command line prints them as one sentence (no traceback unless
``--debug``); every other exception is a bug and is shown in full."""


class PedbenchError(Exception):
    """An error a user can act on; the message says what is wrong and what to do."""


class DatasetError(PedbenchError):
    """A dataset folder or source file is missing, corrupt, truncated or foreign."""


class RegistryError(PedbenchError):
    """A predictor name is unknown, ambiguous, or its plugin failed to load."""


class ResultError(PedbenchError):
    """A result record is malformed or does not match the dataset it claims."""


class SubmissionError(PedbenchError):
    """A submission archive cannot be made, or ``pedbench validate`` refuses it: a member,
    number, hash or fingerprint is not what the records and per-instance values give."""


class SchedulerError(PedbenchError):
    """A scale-out scheduler cannot be used: Dask is missing or the cluster is unreachable."""


class StorageError(PedbenchError):
    """A file or folder cannot be written or read: the disk is full or read-only, a
    permission is missing, or a symbolic link on the way loops."""
