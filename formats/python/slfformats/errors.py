"""The one exception the readers and writers raise."""


class FormatError(ValueError):
    """A file breaks its spec (formats/*.md). The message names the file and,
    for the binary formats, the offset: ``FILE: offset 0xOFF: TEXT``, the same
    text as the C++ reader's where the spec gives one."""


def fail_at(name, offset, text):
    raise FormatError(f"{name}: offset 0x{offset:x}: {text}")
