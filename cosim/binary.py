"""Check an FMU's shared library before it is mapped.

``dlopen`` trusts the file: a truncated binary kills the process with SIGBUS
when the loader touches a segment past the end of the file, and garbage may
do worse. :func:`problems` reads the ELF headers instead (magic, class, byte
order and machine of this platform, a shared object, every segment and
section inside the file) and the dynamic symbol table (the fmi2 functions the
caller needs, defined), so a bad binary is one line naming it. Used on every
load (:func:`cosim.fmu_file.read_fmu`) and by ``armcosim validate``.

Only ELF (Linux) is checked; on other platforms :func:`problems` returns no
problems and leaves the loader to judge.
"""
from __future__ import annotations

import platform
import struct
import sys
from pathlib import Path

COMMON = ("fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate", "fmi2FreeInstance",
          "fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate",
          "fmi2Reset", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal",
          "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate",
          "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
          "fmi2GetDirectionalDerivative")
#: Functions FMI 2.0 requires of a co-simulation FMU (besides COMMON).
CO_SIMULATION = ("fmi2SetRealInputDerivatives", "fmi2GetRealOutputDerivatives", "fmi2DoStep", "fmi2CancelStep",
                 "fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus", "fmi2GetBooleanStatus",
                 "fmi2GetStringStatus")
#: Functions FMI 2.0 requires of a model-exchange FMU (besides COMMON).
MODEL_EXCHANGE = ("fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode",
                  "fmi2CompletedIntegratorStep", "fmi2SetTime", "fmi2SetContinuousStates", "fmi2GetDerivatives",
                  "fmi2GetEventIndicators", "fmi2GetContinuousStates", "fmi2GetNominalsOfContinuousStates")
#: What cosim's master calls (cosim/slave.py).
MASTER = ("fmi2Instantiate", "fmi2FreeInstance", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
          "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2DoStep", "fmi2GetReal", "fmi2SetReal",
          "fmi2GetInteger", "fmi2SetInteger", "fmi2GetBoolean", "fmi2SetBoolean")

_MACHINES = {"x86_64": 62, "amd64": 62, "aarch64": 183, "arm64": 183, "i386": 3, "i686": 3, "armv7l": 40,
             "riscv64": 243, "ppc64le": 21, "ppc64": 21, "s390x": 22}
ET_DYN, PT_LOAD, PT_DYNAMIC, SHT_NOBITS, SHT_DYNSYM = 3, 1, 2, 8, 11
DT_NULL, DT_HASH, DT_STRTAB, DT_SYMTAB, DT_STRSZ, DT_SYMENT = 0, 4, 5, 6, 10, 11


class _Bad(Exception):
    pass


class _Elf:
    """The parts of an ELF file that decide whether dlopen may map it."""

    def __init__(self, data: bytes):
        self.data = data
        if len(data) < 16 or data[:4] != b"\x7fELF":
            raise _Bad("is not a shared library (no ELF header)")
        cls, enc = data[4], data[5]
        if cls not in (1, 2) or enc not in (1, 2):
            raise _Bad("has a corrupt ELF header")
        self.b64 = cls == 2
        self.end = "<" if enc == 1 else ">"
        host64 = sys.maxsize > 2**32
        if self.b64 != host64:
            raise _Bad(f"is a {'64' if self.b64 else '32'}-bit library; this Python is "
                       f"{'64' if host64 else '32'}-bit")
        if (enc == 1) != (sys.byteorder == "little"):
            raise _Bad("has the wrong byte order for this machine")
        fmt = "HHIQQQIHHHHHH" if self.b64 else "HHIIIIIHHHHHH"
        size = struct.calcsize(self.end + fmt)
        if len(data) < 16 + size:
            raise _Bad("is truncated inside its ELF header")
        (self.type, self.machine, _, _, self.phoff, self.shoff, _, _, self.phentsize, self.phnum,
         self.shentsize, self.shnum, _) = struct.unpack_from(self.end + fmt, data, 16)

    def unpack(self, fmt, offset):
        size = struct.calcsize(self.end + fmt)
        if offset < 0 or offset + size > len(self.data):
            raise _Bad("is truncated (a table runs past the end of the file)")
        return struct.unpack_from(self.end + fmt, self.data, offset)

    def _table(self, offset, count, entsize, want, what):
        if count and entsize != want:
            raise _Bad(f"has a corrupt {what} table (entry size {entsize})")
        if offset + count * entsize > len(self.data):
            raise _Bad(f"is truncated: its {what} table ends at byte {offset + count * entsize}, the file has "
                       f"{len(self.data)}")

    def segments(self):
        self._table(self.phoff, self.phnum, self.phentsize, 56 if self.b64 else 32, "program header")
        for i in range(self.phnum):
            off = self.phoff + i * self.phentsize
            if self.b64:
                p_type, _, p_offset, p_vaddr, _, p_filesz, p_memsz, _ = self.unpack("IIQQQQQQ", off)
            else:
                p_type, p_offset, p_vaddr, _, p_filesz, p_memsz, _, _ = self.unpack("IIIIIIII", off)
            yield p_type, p_offset, p_vaddr, p_filesz, p_memsz

    def sections(self):
        if self.shoff == 0:
            return
        self._table(self.shoff, self.shnum, self.shentsize, 64 if self.b64 else 40, "section header")
        for i in range(self.shnum):
            off = self.shoff + i * self.shentsize
            if self.b64:
                _, sh_type, _, _, sh_offset, sh_size, sh_link, _, _, sh_entsize = self.unpack("IIQQQQIIQQ", off)
            else:
                _, sh_type, _, _, sh_offset, sh_size, sh_link, _, _, sh_entsize = self.unpack("IIIIIIIIII", off)
            yield sh_type, sh_offset, sh_size, sh_link, sh_entsize

    def symbol_names(self, symtab, count, strtab, strsz):
        """Names of the defined global or weak symbols of a symbol table."""
        names = set()
        entsize = 24 if self.b64 else 16
        if symtab + count * entsize > len(self.data) or strtab + strsz > len(self.data):
            raise _Bad("is truncated: its dynamic symbol table runs past the end of the file")
        for i in range(count):
            off = symtab + i * entsize
            if self.b64:
                st_name, st_info, _, st_shndx, _, _ = self.unpack("IBBHQQ", off)
            else:
                st_name, _, _, st_info, _, st_shndx = self.unpack("IIIBBH", off)
            if st_shndx == 0 or (st_info >> 4) not in (1, 2) or st_name >= strsz:
                continue
            end = self.data.find(b"\0", strtab + st_name, strtab + strsz)
            if end > 0:
                names.add(self.data[strtab + st_name:end].decode("latin-1"))
        return names


def _dynamic_symbols(elf: _Elf, segments) -> set[str] | None:
    """The dynamic symbols, from the section headers or (without them) from PT_DYNAMIC."""
    sections = list(elf.sections())
    for sh_type, sh_offset, sh_size, _, _ in sections:
        if sh_type != SHT_NOBITS and sh_offset + sh_size > len(elf.data):
            raise _Bad(f"is truncated: a section ends at byte {sh_offset + sh_size}, the file has {len(elf.data)}")
    for sh_type, sh_offset, sh_size, sh_link, sh_entsize in sections:
        if sh_type == SHT_DYNSYM:
            if sh_link >= len(sections) or not sh_entsize:
                raise _Bad("has a corrupt dynamic symbol table")
            _, str_off, str_size, _, _ = sections[sh_link]
            return elf.symbol_names(sh_offset, sh_size // sh_entsize, str_off, str_size)
    dynamic = [s for s in segments if s[0] == PT_DYNAMIC]
    if not dynamic:
        return None
    loads = [s for s in segments if s[0] == PT_LOAD]

    def file_offset(vaddr):
        for _, off, va, filesz, _ in loads:
            if va <= vaddr < va + filesz:
                return off + vaddr - va
        raise _Bad("has a corrupt dynamic section (an address outside its segments)")

    tags, (_, off, _, filesz, _) = {}, dynamic[0]
    step = 16 if elf.b64 else 8
    for pos in range(off, off + filesz - step + 1, step):
        tag, val = elf.unpack("qQ" if elf.b64 else "iI", pos)
        if tag == DT_NULL:
            break
        tags.setdefault(tag, val)
    if DT_SYMTAB not in tags or DT_STRTAB not in tags:
        return set()
    symtab, strtab = file_offset(tags[DT_SYMTAB]), file_offset(tags[DT_STRTAB])
    if DT_HASH in tags:
        count = elf.unpack("II", file_offset(tags[DT_HASH]))[1]
    else:  # the symbol table ends where the string table begins in the usual layout
        count = max(0, (strtab - symtab) // (24 if elf.b64 else 16))
    return elf.symbol_names(symtab, count, strtab, tags.get(DT_STRSZ, len(elf.data) - strtab))


def problems(path, symbols=MASTER) -> list[str]:
    """Why the shared library at ``path`` must not be loaded (empty list: it may).

    Parameters
    ----------
    path : path-like
    symbols : iterable of str
        Functions it must define.
    """
    if platform.system() != "Linux":
        return []
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return ["no such file"]
    except OSError as exc:
        return [f"cannot be read ({exc.strerror or exc})"]
    try:
        elf = _Elf(data)
        if elf.type != ET_DYN:
            return ["is not a shared library (ELF type %d)" % elf.type]
        want = _MACHINES.get(platform.machine().lower())
        if want is not None and elf.machine != want:
            return [f"is built for another processor (ELF machine {elf.machine}; this machine is "
                    f"{platform.machine()})"]
        segments = list(elf.segments())
        if not any(s[0] == PT_LOAD for s in segments):
            return ["is not a shared library (no loadable segment)"]
        for p_type, p_offset, _, p_filesz, p_memsz in segments:
            if p_offset + p_filesz > len(data):
                return [f"is truncated: a segment ends at byte {p_offset + p_filesz}, the file has {len(data)}"]
            if p_type == PT_LOAD and p_filesz > p_memsz:
                return ["has a corrupt loadable segment"]
        names = _dynamic_symbols(elf, segments)
    except _Bad as exc:
        return [str(exc)]
    except struct.error:
        return ["has a corrupt ELF structure"]
    if names is None:
        return ["is not a shared library (no dynamic section)"]
    missing = [s for s in symbols if s not in names]
    if missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        return [f"does not export {', '.join(missing[:3])}{more}"]
    return []


__all__ = ["problems", "COMMON", "CO_SIMULATION", "MODEL_EXCHANGE", "MASTER"]
