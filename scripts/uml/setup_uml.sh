#!/usr/bin/env bash
# Prepare a User-Mode Linux (UML) kernel that has SocketCAN and vcan, for a host
# whose own kernel has no CAN. See docs/hil.md.
#
# Idempotent and cached: the first run downloads Debian's user-mode-linux (sid)
# and libc6 (trixie) packages through a private apt configuration that never
# touches the system's apt state; later runs only check the cache and return.
#
# Cache folder: $CANFIELD_UML_DIR, else ${XDG_CACHE_HOME:-$HOME/.cache}/canfield_ros/uml.
# On success prints the cache folder on the last line of stdout.
#
# Environment:
#   CANFIELD_UML_DIR      cache folder (default above)
#   CANFIELD_UML_REFRESH  set to 1 to fetch and unpack again
set -euo pipefail

log() { printf 'setup_uml: %s\n' "$*" >&2; }
die() { printf 'setup_uml: error: %s\n' "$*" >&2; exit 1; }

UML_DIR="${CANFIELD_UML_DIR:-${XDG_CACHE_HOME:-${HOME:-/root}/.cache}/canfield_ros/uml}"
STAMP="$UML_DIR/ready"
# The patched ELF interpreter path is relative to the working directory
# run_in_uml.sh starts linux.uml from (UML_DIR). It must be no longer than the
# original "/lib64/ld-linux-x86-64.so.2" (27 bytes), which no absolute cache
# path would be.
INTERP_LINK="./ld.so"

# --- host tools the guest runs (the guest's root is the host's /) -------------
ensure_host_packages() {
    local missing=()
    command -v modprobe >/dev/null 2>&1 || missing+=(kmod)
    command -v ip >/dev/null 2>&1 || missing+=(iproute2)
    command -v candump >/dev/null 2>&1 || missing+=(can-utils)
    [ "${#missing[@]}" -eq 0 ] && return 0
    [ "$(id -u)" -eq 0 ] || die "missing host packages ${missing[*]} and not root to install them"
    log "installing host packages: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    if ! apt-get install -y -q --no-install-recommends "${missing[@]}" >&2; then
        apt-get update -q >&2 || die "apt-get update failed"
        apt-get install -y -q --no-install-recommends "${missing[@]}" >&2 \
            || die "apt-get install ${missing[*]} failed"
    fi
}

ensure_host_packages

# One setup at a time (tests may start several runs at once).
mkdir -p "$(dirname "$UML_DIR")"
exec 9>"$UML_DIR.lock"
flock -w 600 9 || die "timed out waiting for another setup_uml.sh (lock $UML_DIR.lock)"

if [ -f "$STAMP" ] && [ "${CANFIELD_UML_REFRESH:-0}" != 1 ] \
   && [ -x "$UML_DIR/linux.uml" ] && [ -e "$UML_DIR/ld.so" ] \
   && [ -d "$UML_DIR/modroot/lib/modules" ]; then
    log "cached: $(cat "$STAMP")"
    printf '%s\n' "$UML_DIR"
    exit 0
fi

command -v python3 >/dev/null 2>&1 || die "python3 is needed to patch the UML binary"
mkdir -p "$UML_DIR"
UML_DIR="$(cd "$UML_DIR" && pwd)"
STAMP="$UML_DIR/ready"
rm -f "$STAMP"

# --- private apt configuration --------------------------------------------------
# Take the Debian archive URI and keyring from the machine's own sources: the
# entry that carries the host's release suite itself (not -security/-updates).
APT_DIR="$UML_DIR/apt"
mkdir -p "$APT_DIR/lists/partial" "$APT_DIR/cache/archives/partial"
read -r DEB_URI DEB_KEYRING < <(python3 - <<'PY'
import glob, os, re

def codename():
    try:
        with open("/etc/os-release") as f:
            for line in f:
                if line.startswith("VERSION_CODENAME="):
                    return line.split("=", 1)[1].strip().strip('"')
    except OSError:
        pass
    return ""

host = codename()
entries = []  # (uri, suites, signed_by)
files = ["/etc/apt/sources.list"] + sorted(glob.glob("/etc/apt/sources.list.d/*.list"))
for path in files:
    try:
        text = open(path).read()
    except OSError:
        continue
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line.startswith("deb "):
            continue
        signed = ""
        m = re.match(r"deb\s+\[([^\]]*)\]\s+(.*)", line)
        rest = line[4:]
        if m:
            for opt in m.group(1).split():
                if opt.startswith("signed-by="):
                    signed = opt.split("=", 1)[1]
            rest = m.group(2)
        parts = rest.split()
        if len(parts) >= 2:
            entries.append((parts[0], [parts[1]], signed))
for path in sorted(glob.glob("/etc/apt/sources.list.d/*.sources")):
    try:
        text = open(path).read()
    except OSError:
        continue
    for stanza in re.split(r"\n\s*\n", text):
        fields = {}
        for line in stanza.splitlines():
            if line.startswith("#") or ":" not in line or line[:1].isspace():
                continue
            k, v = line.split(":", 1)
            fields[k.strip().lower()] = v.strip()
        if "deb" not in fields.get("types", "").split():
            continue
        if fields.get("enabled", "yes").lower() == "no":
            continue
        for uri in fields.get("uris", "").split():
            entries.append((uri, fields.get("suites", "").split(), fields.get("signed-by", "")))

def score(e):
    uri, suites, _ = e
    if "security" in uri:
        return 0
    if host and host in suites:
        return 3
    if any(s in ("stable", "testing", "unstable", "sid", "trixie", "bookworm") for s in suites):
        return 2
    return 1 if uri.rstrip("/").endswith("/debian") else 0

best = max(entries, key=score, default=None)
if best is None or score(best) == 0:
    raise SystemExit("no Debian archive entry found in /etc/apt/sources.list*")
keyring = best[2] or "/usr/share/keyrings/debian-archive-keyring.gpg"
print(best[0], keyring)
PY
) || die "could not find the machine's Debian source in /etc/apt/sources.list*"
[ -n "${DEB_URI:-}" ] || die "could not find the machine's Debian source in /etc/apt/sources.list*"
log "Debian source from this machine's apt config: $DEB_URI (keyring $DEB_KEYRING)"

SOURCES="$APT_DIR/sources.list"
{
    printf 'deb [signed-by=%s] %s sid main\n' "$DEB_KEYRING" "$DEB_URI"
    printf 'deb [signed-by=%s] %s trixie main\n' "$DEB_KEYRING" "$DEB_URI"
} > "$SOURCES"

APT_OPTS=(
    -o "Dir::Etc::sourcelist=$SOURCES"
    -o "Dir::Etc::sourceparts=/dev/null"
    -o "Dir::Etc::preferences=/dev/null"
    -o "Dir::Etc::preferencesparts=/dev/null"
    -o "Dir::State::Lists=$APT_DIR/lists"
    -o "Dir::Cache=$APT_DIR/cache"
    -o "Acquire::Languages=none"
    -o "APT::Sandbox::User=root"
)

log "apt-get update (private lists in $APT_DIR)"
apt-get "${APT_OPTS[@]}" update -q >&2 || die "private apt-get update failed"

DEB_DIR="$UML_DIR/debs"
rm -rf "$DEB_DIR"
mkdir -p "$DEB_DIR"
log "apt-get download user-mode-linux/sid libc6/trixie"
(cd "$DEB_DIR" && apt-get "${APT_OPTS[@]}" download -q user-mode-linux/sid libc6/trixie >&2) \
    || die "apt-get download failed"

ROOT_DIR="$UML_DIR/root"
rm -rf "$ROOT_DIR"
mkdir -p "$ROOT_DIR"
for deb in "$DEB_DIR"/*.deb; do
    log "unpacking $(basename "$deb")"
    dpkg -x "$deb" "$ROOT_DIR"
done
[ -x "$ROOT_DIR/usr/bin/linux.uml" ] || die "usr/bin/linux.uml not found in the user-mode-linux package"
LDSO="$ROOT_DIR/usr/lib/x86_64-linux-gnu/ld-linux-x86-64.so.2"
[ -e "$LDSO" ] || die "ld-linux-x86-64.so.2 not found in the libc6 package"

# --- patch a copy of linux.uml: ELF interpreter -> trixie's ld.so ----------------
ln -sfn "root/usr/lib/x86_64-linux-gnu/ld-linux-x86-64.so.2" "$UML_DIR/ld.so"
python3 - "$ROOT_DIR/usr/bin/linux.uml" "$UML_DIR/linux.uml.tmp" "$INTERP_LINK" <<'PY'
import struct, sys
src, dst, new = sys.argv[1], sys.argv[2], sys.argv[3].encode()
data = bytearray(open(src, "rb").read())
if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
    raise SystemExit("not a little-endian ELF64 binary: " + src)
e_phoff, = struct.unpack_from("<Q", data, 0x20)
e_phentsize, e_phnum = struct.unpack_from("<HH", data, 0x36)
for i in range(e_phnum):
    off = e_phoff + i * e_phentsize
    p_type, = struct.unpack_from("<I", data, off)
    if p_type != 3:  # PT_INTERP
        continue
    p_offset, = struct.unpack_from("<Q", data, off + 8)
    p_filesz, = struct.unpack_from("<Q", data, off + 32)
    old = bytes(data[p_offset:p_offset + p_filesz]).rstrip(b"\0")
    if len(new) + 1 > p_filesz:
        raise SystemExit("new interpreter path too long: %r > %d bytes" % (new, p_filesz - 1))
    data[p_offset:p_offset + p_filesz] = new + b"\0" * (p_filesz - len(new))
    open(dst, "wb").write(data)
    print("patched PT_INTERP %s -> %s" % (old.decode(), new.decode()), file=sys.stderr)
    break
else:
    raise SystemExit("no PT_INTERP in " + src)
PY
chmod 755 "$UML_DIR/linux.uml.tmp"
mv -f "$UML_DIR/linux.uml.tmp" "$UML_DIR/linux.uml"

# --- modules layout for `modprobe -d $UML_DIR/modroot` --------------------------
MOD_BASE="$ROOT_DIR/usr/lib/uml/modules"
UML_VERSION="$(ls -1 "$MOD_BASE" 2>/dev/null | head -n 1)"
[ -n "$UML_VERSION" ] || die "no modules folder under usr/lib/uml/modules"
rm -rf "$UML_DIR/modroot"
mkdir -p "$UML_DIR/modroot/lib/modules"
ln -sfn "$MOD_BASE/$UML_VERSION" "$UML_DIR/modroot/lib/modules/$UML_VERSION"
if [ ! -s "$MOD_BASE/$UML_VERSION/modules.dep" ]; then
    log "running depmod for $UML_VERSION"
    depmod -b "$UML_DIR/modroot" "$UML_VERSION"
fi
for m in can can-raw can-bcm vcan; do
    modprobe -d "$UML_DIR/modroot" -S "$UML_VERSION" --show-depends "$m" >/dev/null 2>&1 \
        || die "module $m not found for UML $UML_VERSION"
done

UML_PKG="$(basename "$DEB_DIR"/user-mode-linux_*.deb .deb)"
LIBC_PKG="$(basename "$DEB_DIR"/libc6_*.deb .deb)"
printf '%s %s kernel=%s\n' "$UML_PKG" "$LIBC_PKG" "$UML_VERSION" > "$STAMP"
printf '%s\n' "$UML_VERSION" > "$UML_DIR/uml_version"
# The package lists and .deb files are not needed any more (about 80 MB).
rm -rf "$APT_DIR" "$DEB_DIR"
log "ready: $(cat "$STAMP") in $UML_DIR"
printf '%s\n' "$UML_DIR"
