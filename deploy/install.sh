#!/bin/sh
# Install (or remove) the sipose appliance on Ubuntu 22.04 (JetPack 6, Python 3.10) or Debian 12:
#   a `sipose` system user and group, a venv at /opt/sipose/venv with the runtime built from this source
#   tree, the models in /opt/sipose/models, /etc/default/sipose, /etc/sipose/config.json (never
#   overwritten), the systemd unit and the udev rules; then reloads systemd and udev and enables the unit.
# Running it again updates the runtime and keeps the config. See usage() for the options.
set -eu
umask 022

usage() {
    cat <<'EOF'
usage: deploy/install.sh [options]            install or update (run as root)
       deploy/install.sh --uninstall [--purge] remove what it installed

  --root DIR              install into DIR instead of / (a throwaway root for tests: no live user,
                          systemd or udev is touched; useradd/groupadd/systemctl work inside DIR)
  --python PY             interpreter the venv is made from (default python3; >= 3.10)
  --wheelhouse DIR        install offline: pip --no-index --find-links DIR (DIR holds the runtime's
                          dependency wheels and setuptools>=77 for building sipose)
  --mediapipe-wheel FILE  offline BlazePose models: take them from this mediapipe wheel
  --recordings DIR        record to DIR instead of /var/lib/sipose/recordings (e.g. an SD card mount;
                          its parent must exist): written to a new config and to a unit drop-in
                          (ReadWritePaths=DIR); --purge removes DIR only if it is empty
  --system-site-packages  the venv also sees PY's site packages (e.g. JetPack's own onnxruntime-gpu)
  --no-deps               do not install dependencies (they come from the system site packages)
  --no-build-isolation    build the sipose wheel with PY's own pip and setuptools (>= 77)
  --uninstall             remove the unit, the rules, /opt/sipose and /etc/default/sipose; keep the
                          config, the recordings, the state and the user
  --purge                 with --uninstall: also remove /etc/sipose, /var/lib/sipose and the user
EOF
}

say() { printf 'install.sh: %s\n' "$*"; }
die() { printf 'install.sh: error: %s\n' "$*" >&2; exit 1; }
run() { say "+ $*"; "$@"; }

SRC=$(cd "$(dirname "$0")/.." && pwd)
ROOT=""
PY=python3
WHEELHOUSE=""
MEDIAPIPE_WHEEL=""
RECORDINGS=""
SYSTEM_SITE=0
NO_DEPS=0
NO_BUILD_ISOLATION=0
UNINSTALL=0
PURGE=0

need_value() { [ "$2" -ge 2 ] || die "$1 needs a value"; }
while [ $# -gt 0 ]; do
    case "$1" in
        --root) need_value "$1" $#; ROOT=$2; shift 2 ;;
        --python) need_value "$1" $#; PY=$2; shift 2 ;;
        --wheelhouse) need_value "$1" $#; WHEELHOUSE=$2; shift 2 ;;
        --mediapipe-wheel) need_value "$1" $#; MEDIAPIPE_WHEEL=$2; shift 2 ;;
        --recordings) need_value "$1" $#; RECORDINGS=$2; shift 2 ;;
        --system-site-packages) SYSTEM_SITE=1; shift ;;
        --no-deps) NO_DEPS=1; shift ;;
        --no-build-isolation) NO_BUILD_ISOLATION=1; shift ;;
        --uninstall) UNINSTALL=1; shift ;;
        --purge) PURGE=1; shift ;;
        -h|--help) usage; exit 0 ;;
        *) usage >&2; die "unknown option $1" ;;
    esac
done

# --- where things go (inside ROOT; paths written into files are the live ones) -----------------------
OPT=/opt/sipose
VENV=$OPT/venv
MODELS=$OPT/models
STATE=/var/lib/sipose
DEFAULT_RECORDINGS=$STATE/recordings
CONFIG_DIR=/etc/sipose
CONFIG=$CONFIG_DIR/config.json
ENV_FILE=/etc/default/sipose
UNIT=/etc/systemd/system/sipose.service
DROPIN_DIR=/etc/systemd/system/sipose.service.d
DROPIN=$DROPIN_DIR/recordings.conf
RULES=/etc/udev/rules.d/99-sipose.rules
NAME=sipose

[ $PURGE -eq 0 ] || [ $UNINSTALL -eq 1 ] || die "--purge goes with --uninstall"
[ "$(id -u)" -eq 0 ] || die "run as root (useradd, chown and the system folders need it; --root too)"
if [ -n "$ROOT" ]; then
    case "$ROOT" in /*) ;; *) die "--root needs an absolute path, got $ROOT" ;; esac
    [ "$ROOT" != / ] || die "--root / is the live system: leave --root out"
    [ -d "$ROOT" ] || die "--root $ROOT is not a folder"
    ROOT=$(cd "$ROOT" && pwd)
fi
# systemd is the init system of the machine we change (sd_booted(3)); never with --root.
LIVE_SYSTEMD=0
[ -z "$ROOT" ] && [ -d /run/systemd/system ] && LIVE_SYSTEMD=1

# --- the user and group: in ROOT's own files with --root, via NSS on the live system -----------------
has_user() {
    if [ -n "$ROOT" ]; then grep -q "^$NAME:" "$ROOT/etc/passwd" 2>/dev/null; else getent passwd $NAME >/dev/null; fi
}
has_group() {
    if [ -n "$ROOT" ]; then grep -q "^$NAME:" "$ROOT/etc/group" 2>/dev/null; else getent group $NAME >/dev/null; fi
}
# Numeric ids: chown must not resolve the name on the live system when installing into ROOT.
uid_of() {
    if [ -n "$ROOT" ]; then awk -F: -v n=$NAME '$1 == n { print $3 }' "$ROOT/etc/passwd"; else id -u $NAME; fi
}
gid_of() {
    if [ -n "$ROOT" ]; then awk -F: -v n=$NAME '$1 == n { print $3 }' "$ROOT/etc/group"
    else getent group $NAME | cut -d: -f3; fi
}
# useradd/groupadd/userdel/groupdel --root chroot into ROOT and edit its passwd, group, shadow, gshadow.
root_opt() { [ -z "$ROOT" ] || printf '%s\n' "--root=$ROOT"; }
systemctl_opt() { [ -z "$ROOT" ] || printf '%s\n' "--root=$ROOT"; }

# The recordings folder a drop-in names (an earlier --recordings), if any.
dropin_recordings() {
    [ -f "$ROOT$DROPIN" ] && sed -n 's/^ReadWritePaths=-\{0,1\}//p' "$ROOT$DROPIN" | head -n 1
    return 0
}

uninstall() {
    custom=$(dropin_recordings)
    if [ -f "$ROOT$UNIT" ]; then
        if [ $LIVE_SYSTEMD -eq 1 ]; then
            run systemctl disable --now sipose.service || say "sipose.service was not running"
        else
            # shellcheck disable=SC2046  # no option at all on the live system
            run systemctl $(systemctl_opt) disable sipose.service
        fi
    fi
    for f in "$UNIT" "$DROPIN" "$RULES" "$ENV_FILE"; do
        if [ -e "$ROOT$f" ]; then run rm -f "$ROOT$f"; fi
    done
    if [ -d "$ROOT$DROPIN_DIR" ]; then run rmdir "$ROOT$DROPIN_DIR" || say "kept $DROPIN_DIR (other drop-ins)"; fi
    if [ -e "$ROOT$OPT" ]; then run rm -rf "$ROOT$OPT"; fi
    if [ $PURGE -eq 1 ]; then
        if [ -e "$ROOT$CONFIG_DIR" ]; then run rm -rf "$ROOT$CONFIG_DIR"; fi
        if [ -e "$ROOT$STATE" ]; then run rm -rf "$ROOT$STATE"; fi
        if [ -n "$custom" ] && [ -d "$ROOT$custom" ]; then
            # A folder named by the operator, perhaps on a card with other data: only ever removed empty.
            run rmdir "$ROOT$custom" || say "kept $custom: it holds recordings (remove it yourself)"
        fi
        # shellcheck disable=SC2046
        if has_user; then run userdel $(root_opt) $NAME; fi
        # shellcheck disable=SC2046
        if has_group; then run groupdel $(root_opt) $NAME; fi
    else
        say "kept $CONFIG, $STATE (state and recordings) and the $NAME user; --purge removes them"
    fi
    if [ $LIVE_SYSTEMD -eq 1 ]; then
        run systemctl daemon-reload
        run udevadm control --reload
    fi
    say "removed sipose${ROOT:+ from $ROOT}"
}

if [ $UNINSTALL -eq 1 ]; then
    uninstall
    exit 0
fi

# --- checks before changing anything ---------------------------------------------------------------
{ [ -f "$SRC/pyproject.toml" ] && [ -d "$SRC/edge" ]; } || die "$SRC is not the sipose source tree"
[ -d "$SRC/models/artifacts" ] || die "$SRC/models/artifacts is missing (the shipped fusion models)"
command -v "$PY" >/dev/null || die "--python $PY not found"
"$PY" -c 'import sys; sys.exit(sys.version_info < (3, 10))' || die "$PY is older than Python 3.10"
[ -z "$WHEELHOUSE" ] || [ -d "$WHEELHOUSE" ] || die "--wheelhouse $WHEELHOUSE is not a folder"
[ -z "$MEDIAPIPE_WHEEL" ] || [ -f "$MEDIAPIPE_WHEEL" ] || die "--mediapipe-wheel $MEDIAPIPE_WHEEL not found"
if [ -n "$RECORDINGS" ]; then
    case "$RECORDINGS" in
        /*/*) ;;
        *) die "--recordings needs an absolute folder below a parent folder, got $RECORDINGS" ;;
    esac
    case "$RECORDINGS" in *..*|*\ *|*/) die "--recordings $RECORDINGS: no '..', spaces or trailing /" ;; esac
    [ -d "$ROOT$(dirname "$RECORDINGS")" ] || die "the parent of --recordings $RECORDINGS must exist"
fi
PIP_INDEX=""
[ -z "$WHEELHOUSE" ] || PIP_INDEX="--no-index --find-links=$(cd "$WHEELHOUSE" && pwd)"
# fetch_models runs `pip download`: no cache left in root's home.
export PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1

# --- user and group ----------------------------------------------------------------------------------
# shellcheck disable=SC2046
if has_group; then say "group $NAME exists"; else run groupadd $(root_opt) --system $NAME; fi
# shellcheck disable=SC2046
if has_user; then
    say "user $NAME exists"
else
    run useradd $(root_opt) --system --gid $NAME --home-dir $STATE --no-create-home \
        --shell /usr/sbin/nologin --comment "sipose motion capture" $NAME
fi
USER_ID=$(uid_of)
GROUP_ID=$(gid_of)
{ [ -n "$USER_ID" ] && [ -n "$GROUP_ID" ]; } || die "cannot find the ids of user and group $NAME"

# --- state and recordings folders (the service's only writable places) ------------------------------
run install -d -m 0750 -o "$USER_ID" -g "$GROUP_ID" "$ROOT$STATE" "$ROOT$DEFAULT_RECORDINGS"
[ -z "$RECORDINGS" ] || run install -d -m 0750 -o "$USER_ID" -g "$GROUP_ID" "$ROOT$RECORDINGS"

# --- the venv and the runtime --------------------------------------------------------------------------
if [ -x "$ROOT$VENV/bin/python" ]; then
    say "venv $VENV exists"
else
    site=""
    [ $SYSTEM_SITE -eq 0 ] || site=--system-site-packages
    run "$PY" -m venv $site "$ROOT$VENV" || die "cannot make a venv with $PY (Debian/Ubuntu: apt install python3-venv)"
fi
WORK=$(mktemp -d "${TMPDIR:-/tmp}/sipose-install.XXXXXX")
trap 'rm -rf "$WORK"' EXIT
# Built from a clean copy of what the wheel is made of, so no build/ folder of an earlier build (with
# files since deleted) leaks into it, and the source tree is left as it was.
say "copying the package sources of $SRC to $WORK/src"
mkdir "$WORK/src"
(
    cd "$SRC"
    set -- pyproject.toml README.md edge models
    for extra in LICENSE* LICENCE* setup.py setup.cfg MANIFEST.in; do
        if [ -e "$extra" ]; then set -- "$@" "$extra"; fi
    done
    tar -cf - --exclude=__pycache__ --exclude='*.egg-info' --exclude=models/artifacts "$@"
) | (cd "$WORK/src" && tar -xf -)
# shellcheck disable=SC2086  # PIP_INDEX is a list of options
if [ $NO_BUILD_ISOLATION -eq 1 ]; then
    run "$PY" -m pip wheel --no-cache-dir --disable-pip-version-check --no-deps --no-build-isolation \
        --wheel-dir "$WORK/wheel" "$WORK/src"
else
    run "$ROOT$VENV/bin/pip" wheel --no-cache-dir --no-deps $PIP_INDEX --wheel-dir "$WORK/wheel" "$WORK/src"
fi
WHEEL=$(ls "$WORK"/wheel/sipose-*.whl)
# shellcheck disable=SC2086
[ $NO_DEPS -eq 1 ] || run "$ROOT$VENV/bin/pip" install --no-cache-dir $PIP_INDEX "$WHEEL"
# The same version number does not mean the same code: always replace the installed copy.
run "$ROOT$VENV/bin/pip" install --no-cache-dir --no-deps --force-reinstall "$WHEEL"

# --- models: the shipped fusion models, then the BlazePose files (fetched once, at install time) -----
run rm -rf "$ROOT$MODELS"
run mkdir -p "$ROOT$MODELS"
run cp -R "$SRC/models/artifacts/." "$ROOT$MODELS/"
if [ -n "$MEDIAPIPE_WHEEL" ]; then
    run "$ROOT$VENV/bin/python" -m edge.perception.fetch_models --dest "$ROOT$MODELS/blazepose" \
        --wheel "$MEDIAPIPE_WHEEL"
else
    run "$ROOT$VENV/bin/python" -m edge.perception.fetch_models --dest "$ROOT$MODELS/blazepose"
fi

# --- configuration -------------------------------------------------------------------------------------
run mkdir -p "$ROOT/etc/default"
say "writing $ENV_FILE"
cat > "$ROOT$ENV_FILE" <<EOF
# Written by sipose's deploy/install.sh (rewritten on every install); read by sipose.service.
# Local settings belong in a drop-in: systemctl edit sipose (Environment=NAME=VALUE).
SIPOSE_MODEL_DIR=$MODELS
SIPOSE_STATE_DIR=$STATE
EOF
chmod 0644 "$ROOT$ENV_FILE"
run install -d -m 0755 "$ROOT$CONFIG_DIR"
if [ -e "$ROOT$CONFIG" ]; then
    say "kept the existing $CONFIG"
    if [ -n "$RECORDINGS" ]; then say "note: set \"recordings\": \"$RECORDINGS\" in $CONFIG yourself"; fi
else
    # Group sipose reads it; only root changes it.
    run install -m 0640 -o 0 -g "$GROUP_ID" "$SRC/deploy/config.json" "$ROOT$CONFIG"
    if [ -n "$RECORDINGS" ]; then
        say "setting \"recordings\": \"$RECORDINGS\" in $CONFIG"
        "$ROOT$VENV/bin/python" - "$ROOT$CONFIG" "$RECORDINGS" <<'EOF'
import json
import sys

path, recordings = sys.argv[1], sys.argv[2]
with open(path) as f:
    config = json.load(f)
config["recordings"] = recordings
with open(path, "w") as f:
    f.write(json.dumps(config, indent=2) + "\n")
EOF
    fi
fi

# --- the unit, its drop-in, the udev rules -------------------------------------------------------------
run install -D -m 0644 "$SRC/deploy/sipose.service" "$ROOT$UNIT"
if [ -n "$RECORDINGS" ]; then
    run install -d -m 0755 "$ROOT$DROPIN_DIR"
    say "writing $DROPIN"
    cat > "$ROOT$DROPIN" <<EOF
# Written by sipose's deploy/install.sh --recordings: the recordings folder must be writable
# (the unit has ProtectSystem=strict).
[Service]
ReadWritePaths=-$RECORDINGS
EOF
    chmod 0644 "$ROOT$DROPIN"
elif [ -e "$ROOT$DROPIN" ]; then
    say "kept $DROPIN (recordings in $(dropin_recordings))"
fi
run install -D -m 0644 "$SRC/deploy/99-sipose.rules" "$ROOT$RULES"

# --- tell systemd and udev -----------------------------------------------------------------------------
if [ $LIVE_SYSTEMD -eq 1 ]; then
    run systemctl daemon-reload
    run udevadm control --reload
    # Devices already plugged in get the new group and mode now, not at the next plug.
    run udevadm trigger --action=change --subsystem-match=hidraw --subsystem-match=tty
    run udevadm trigger --action=change --subsystem-match=usb --attr-match=idVendor=03e7
fi
# Works offline too (--root, or an image being built without a running systemd): it only makes links.
# shellcheck disable=SC2046
run systemctl $(systemctl_opt) enable sipose.service
# An update takes effect now if the service runs (try-restart leaves a stopped one stopped).
[ $LIVE_SYSTEMD -eq 0 ] || run systemctl try-restart sipose.service
say "installed sipose${ROOT:+ into $ROOT}"
if [ $LIVE_SYSTEMD -eq 1 ]; then
    say "start it with: systemctl start sipose; follow it with: journalctl -u sipose -f"
fi
