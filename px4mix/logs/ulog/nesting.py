"""ULog format definitions that nest their own type (a damaged field type naming its own or an enclosing format).

pyulog flattens nested types recursively while it reads each subscription ('A' message), for every topic whether
it is wanted or not; a format on a nesting cycle recursed until Python's recursion limit, built a field list
whose names grow with the depth (355 MB for a 2.5 MB log: seed 16 ulog #284) and ended in RecursionError for
the whole file. Such formats are found here from the definitions and renamed in an in-memory copy (same length,
so appended-data offsets stay valid): pyulog then cannot find them, and the subscriptions that reach them are
dropped as unknown formats, so only the topics nesting the damaged type are lost.
"""

from __future__ import annotations

_BASIC = {"int8_t", "uint8_t", "bool", "char", "int16_t", "uint16_t", "int32_t", "uint32_t", "float", "int64_t",
          "uint64_t", "double"}


def _nested_types(fields: str) -> list[str]:
    """Non-basic field types of a format's field list, split as pyulog splits them."""
    out = []
    for field in fields.split(";"):
        if field:
            type_str = field.split(" ")[0]
            name = type_str.split("[", 1)[0]
            if name not in _BASIC:
                out.append(name)
    return out


def format_cycles(head: bytes, positions) -> dict[str, tuple[int, list[str]]]:
    """Formats on a nesting cycle: name -> (byte offset of its 'F' message, names of the formats that nest it,
    itself included). ``positions`` are the message offsets of the definitions section in ``head``; a later
    definition of a name replaces an earlier one, as in pyulog."""
    defs: dict[str, tuple[int, list[str]]] = {}
    for p in positions:
        p = int(p)
        if p + 3 > len(head) or head[p + 2] != ord("F"):
            continue
        size = head[p] | (head[p + 1] << 8)
        name, _, fields = head[p + 3: p + 3 + size].decode("utf-8", "replace").partition(":")
        defs[name] = (p, _nested_types(fields))
    edges = {n: [t for t in nested if t in defs] for n, (_, nested) in defs.items()}

    def reaches(start: str, goal: str) -> bool:
        seen, stack = set(), list(edges[start])
        while stack:
            n = stack.pop()
            if n == goal:
                return True
            if n not in seen:
                seen.add(n)
                stack.extend(edges[n])
        return False

    cyclic = [n for n in edges if reaches(n, n)]
    return {c: (defs[c][0], sorted(n for n in edges if n == c or reaches(n, c))) for c in cyclic}


def rename_formats(data: bytearray, cycles: dict[str, tuple[int, list[str]]]) -> None:
    """Rename each cyclic format's definition in ``data`` (in place, same length): first character -> '#'."""
    for name, (p, _) in cycles.items():
        if name:
            data[p + 3] = ord("#") if name[0] != "#" else ord("$")
