#!/usr/bin/env bash
# data-fetch.sh: download (or copy) the Sydney Victoria Park dataset, and optionally Tim
# Bailey's simulator maps, verifying every file before it is moved into place.
# Run with --help for the options. Needs bash, curl or wget, and coreutils
# (sha1sum/sha256sum, or shasum on macOS).
set -euo pipefail

SCRIPT_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

usage() {
    cat <<'EOF'
Usage: ./data-fetch.sh [OPTIONS]

Downloads the Victoria Park files into data/victoria-park/ (next to this script) from
public GitHub mirrors, or copies them from a local folder, and checks each file (size,
git blob id, SHA-256 where known) before moving it into place. Files already present
and verified are skipped; a file that fails verification is deleted and the script
stops with an error. Interrupted runs leave no partial files; re-running completes.

Options:
  --set SETS          which files, comma-separated (default: detections)
                        detections  inputs.dat measurements.dat gps.dat   (~4.5 MB)
                        ascii       Sensors_manager.txt DRS.txt GPS.txt LASER.txt (~18 MB)
                        matlab      aa3_dr.mat aa3_gpsx.mat aa3_lsr2.mat  (~6 MB)
                        satellite   satellite/VictoriaParkSatellite.png and its
                                    lowRes copy (~0.7 MB; see --satellite)
                        all         all of the above
  --dest DIR          where to put them (default: data/victoria-park next to this script)
  --from DIR          copy from DIR instead of downloading (same verification)
  --base-url URL      download every file as URL/FILENAME instead of from the mirrors
                      (the satellite images too: URL/VictoriaParkSatellite.png)
  --available         with --from: take the requested files DIR has and skip (with a
                      note) those it lacks, e.g. LASER.txt and aa3_lsr2.mat, which the
                      shared copy does not carry; without it a missing file is an error
  --satellite         also fetch the satellite image of the park (the satellite set)
                      into DEST/satellite/; from the mirror's data/VictoriaPark/ (or
                      URL/NAME with --base-url), from DIR/satellite/ with --from. It is
                      for drawing maps over and for the canopy check; its imagery's origin
                      is not stated by the mirror, so the project never commits it
  --maps              also fetch Bailey's simulator maps (example_webmap.mat,
                      example_densemap.mat; with --from/--maps-from also the CSV copies
                      when present)
  --maps-dest DIR     where to put the maps (default: data/simulator next to this script);
                      --maps-dir DIR is the same (the name vpslam's commands use)
  --maps-from DIR     copy the maps from DIR (default with --from: DIR/../simulator)
  --maps-base-url URL download the maps as URL/FILENAME
  -h, --help          show this help

Mirrors: kykleung/RFS-SLAM (text files, satellite images), tzuyichiu/EKF-SLAM-2D (MAT-files),
OpenSLAM-org/openslam_bailey-slam (maps), as https://raw.githubusercontent.com/OWNER/REPO/BRANCH/PATH.

Examples:
  ./data-fetch.sh                                        # detections set from the mirror
  ./data-fetch.sh --set all --maps                       # everything
  ./data-fetch.sh --from ../shared/data/victoria-park --maps
  ./data-fetch.sh --set all --available --from ../shared/data/victoria-park --maps   # CI
  ./data-fetch.sh --satellite                            # detections set and the satellite image
With --from, the laser-samples/ scans (raw scans used by the detector tests) are copied
too when DIR has them.
Exit status: 0 on success, 1 if a file is missing, fails to download or to verify,
2 on a usage error.
EOF
}

# name|set|mirror (OWNER/REPO/BRANCH/PATH)|bytes|git blob id|sha256 ("-" = unknown)
VP_FILES='
inputs.dat|detections|kykleung/RFS-SLAM/master/data/VictoriaPark/inputs.dat|2044185|4a1c563d888aa3155c4f9e59e6516296d53a9006|94353fa7a529f8a9e9770e69363d27472fe414f3637a107dce54a7f8db96e7d8
measurements.dat|detections|kykleung/RFS-SLAM/master/data/VictoriaPark/measurements.dat|2330856|080b7a2ed09e4a5604e5c2749634423f83e8599f|b0737e2d312cbb80d466a8f1d6048e11dd06939a5ffb63becc8b954cde149746
gps.dat|detections|kykleung/RFS-SLAM/master/data/VictoriaPark/gps.dat|147378|0326dc1d19e4142e938232c2cc25cbd127663166|944657cdaacdb9c421bf3a7ec1af95f05a8b9fefb513374f1f617bacc5426c07
Sensors_manager.txt|ascii|kykleung/RFS-SLAM/master/data/VictoriaPark/Sensors_manager.txt|1187361|fc867d047625d02b481f9388f91a105585501d20|b069e0f2c4f6e50c940d3bde3e2c5bbcd2f17b2cb45e837d04bb767a10f32671
DRS.txt|ascii|kykleung/RFS-SLAM/master/data/VictoriaPark/DRS.txt|1468022|6b54c2c41323d6fc66995173eb0889f64dd53da7|48ada1889e585098a81f07fbc1cedaa62e763d590dcb48b45bf62e4dc3cf7e2b
GPS.txt|ascii|kykleung/RFS-SLAM/master/data/VictoriaPark/GPS.txt|22094|c4f8e53733070a7dd1cb78e32c901c73a0dc935c|995042fbb8e938078a7eb75ece7e3ec168e2441325afb6cb804ac597ee0da0e6
LASER.txt|ascii|kykleung/RFS-SLAM/master/data/VictoriaPark/LASER.txt|-|385e943b5ba8abee444a1fac8abb0b394c3b6e4a|-
aa3_dr.mat|matlab|tzuyichiu/EKF-SLAM-2D/main/aa3_dr.mat|1239216|f6184e058c330c8537e8d114eded3b995b5c8e46|6ce2c4f757023b7d275cc14f24ff2ffcca21ea68cfa360bc854e620a706eb358
aa3_gpsx.mat|matlab|tzuyichiu/EKF-SLAM-2D/main/aa3_gpsx.mat|89624|de3936a757ba7da811ed84aeab0d20f4b21bd001|521fc4c6e0ea3851ffb463c3d9c0578044e9178c4fb87f37c703bb587f38c755
aa3_lsr2.mat|matlab|tzuyichiu/EKF-SLAM-2D/main/aa3_lsr2.mat|-|81d26c5a9d3c038f663300e40fce0984a64eb246|-
satellite/VictoriaParkSatellite.png|satellite|kykleung/RFS-SLAM/master/data/VictoriaPark/VictoriaParkSatellite.png|534442|65cd26b7fe2c454e8f7ed50a482b2648ef105bce|39bbc4123c6d7cfcc8ce7577bb7af0e75bda421dd1016c4669952e4651e4a653
satellite/VictoriaParkSatellite_lowRes.png|satellite|kykleung/RFS-SLAM/master/data/VictoriaPark/VictoriaParkSatellite_lowRes.png|148646|b290c9b984f1dff80b309c3b5a26cf254bac372c|b781b0c6129dd59bd3cc7313756a11dd0e84358b44afb5ee845d05397789ffb7
laser-samples/scans_00.txt|samples|-|6456|-|6c55b546a2815ab7b80099e4966bf904b08cb9d19add3fb2968dbbb9df019c11
laser-samples/scans_02.txt|samples|-|12824|-|44d225a12e8dcfcf2f9aceb2cff65acc0549943edcae2fa9a486aa37820cb387
laser-samples/scans_04.txt|samples|-|14962|-|aa04a985ba1794426565ff375db7a0efe0ca283e8e93fccce64272a1244d0458
laser-samples/scans_06.txt|samples|-|15019|-|682de8890b97a04600bad15cb3bc32369f1d7c58fd3f01eb83c4c56505ee52d5
laser-samples/scans_08.txt|samples|-|2151|-|d68cffd00714eeac0922b6ae2d2868fc40bf51294faa3773ebf591e0a7a5993c
laser-samples/scans_10.txt|samples|-|12938|-|5d45a6081857b204b7aab4140844e84036dc1d0347cbc4ec04ef1901e958d7ab
laser-samples/scans_12.txt|samples|-|4302|-|9c3716855bf577fc8d08e04ef0b148956f39c39a4875dd7b7ddf6d5d8dc6732b
laser-samples/scans_14.txt|samples|-|2158|-|c58625fc987c511c51faba7dfc6e1613295c08c263723112faee6f73e2c3ec81
'

# name|kind (mat = on the mirror; csv = local copies only)|mirror|bytes|git blob id|sha256
MAP_FILES='
example_webmap.mat|mat|OpenSLAM-org/openslam_bailey-slam/master/ekfslam_v1/example_webmap.mat|1072|c8bf24673c931b469aaa7a1a360225d887641191|810c313a9bf64284822d3ab80549ef9f83d2d6b3b35a2f021cce7210f0ffb603
example_densemap.mat|mat|OpenSLAM-org/openslam_bailey-slam/master/ekfslam_v2/example_densemap.mat|2672|e406a8f393510cd5a4bc202c99a836e9e913cabd|39291c6f3b5cd05d9ca7ad699a8e82779fc7ad1d6b2296a3d13c7523ccd0b342
example_webmap_landmarks.csv|csv|-|1315|-|640128d0c105478af3b3d18e318fe573f1624f7ddd188029fc58d772edc1f3b7
example_webmap_waypoints.csv|csv|-|641|-|8f32cb2c4b981d8dab95a1f8adf4ea5963d24ba996e345824d74736dcdf0f5d7
example_densemap_landmarks.csv|csv|-|5073|-|e93ee0fe5d00ee110c67c1fd476648ef7ad16ca72344532407cb77e89365404a
example_densemap_waypoints.csv|csv|-|641|-|8f32cb2c4b981d8dab95a1f8adf4ea5963d24ba996e345824d74736dcdf0f5d7
'

DEST="$SCRIPT_DIR/data/victoria-park"
MAPS_DEST="$SCRIPT_DIR/data/simulator"
SETS="detections"
FROM=""
BASE_URL=""
MAPS=0
SATELLITE=0
AVAILABLE=0
MAPS_FROM=""
MAPS_BASE_URL=""

die_usage() {
    printf 'data-fetch.sh: %s (see --help)\n' "$1" >&2
    exit 2
}

need_value() {
    if [ "$#" -lt 2 ] || [ -z "$2" ]; then
        die_usage "$1 needs a value"
    fi
}

while [ "$#" -gt 0 ]; do
    case "$1" in
        -h | --help) usage; exit 0 ;;
        --set) need_value "$@"; SETS="$2"; shift 2 ;;
        --dest) need_value "$@"; DEST="$2"; shift 2 ;;
        --from) need_value "$@"; FROM="$2"; shift 2 ;;
        --base-url) need_value "$@"; BASE_URL="${2%/}"; shift 2 ;;
        --available) AVAILABLE=1; shift ;;
        --satellite) SATELLITE=1; shift ;;
        --maps) MAPS=1; shift ;;
        --maps-dest | --maps-dir) need_value "$@"; MAPS_DEST="$2"; shift 2 ;;
        --maps-from) need_value "$@"; MAPS_FROM="$2"; shift 2 ;;
        --maps-base-url) need_value "$@"; MAPS_BASE_URL="${2%/}"; shift 2 ;;
        *) die_usage "unknown option '$1'" ;;
    esac
done

WANT_DETECTIONS=0
WANT_ASCII=0
WANT_MATLAB=0
WANT_SATELLITE="$SATELLITE"
IFS=',' read -r -a SET_LIST <<<"$SETS"
if [ "${#SET_LIST[@]}" -eq 0 ]; then
    die_usage "--set needs at least one of detections, ascii, matlab, all"
fi
for s in "${SET_LIST[@]}"; do
    case "$s" in
        detections) WANT_DETECTIONS=1 ;;
        ascii) WANT_ASCII=1 ;;
        matlab) WANT_MATLAB=1 ;;
        satellite) WANT_SATELLITE=1 ;;
        all) WANT_DETECTIONS=1; WANT_ASCII=1; WANT_MATLAB=1; WANT_SATELLITE=1 ;;
        *) die_usage "unknown set '$s' (expected detections, ascii, matlab, satellite or all)" ;;
    esac
done
if [ "$AVAILABLE" -eq 1 ] && [ -z "$FROM" ]; then
    die_usage "--available goes with --from"
fi
if [ -n "$FROM" ] && [ -n "$BASE_URL" ]; then
    die_usage "--from and --base-url exclude each other"
fi
if [ -n "$FROM" ] && [ ! -d "$FROM" ]; then
    printf 'error: --from %s: no such folder\n' "$FROM" >&2
    exit 1
fi
if [ "$MAPS" -eq 1 ] && [ -z "$MAPS_FROM" ] && [ -n "$FROM" ] && [ -z "$MAPS_BASE_URL" ]; then
    sibling="$(cd "$FROM" && pwd)/../simulator"
    if [ -d "$sibling" ]; then
        MAPS_FROM="$(cd "$sibling" && pwd)"
    else
        printf 'error: --maps with --from: no simulator folder at %s; pass --maps-from DIR or --maps-base-url URL\n' \
            "$sibling" >&2
        exit 1
    fi
fi
if [ -n "$MAPS_FROM" ] && [ ! -d "$MAPS_FROM" ]; then
    printf 'error: --maps-from %s: no such folder\n' "$MAPS_FROM" >&2
    exit 1
fi

# The temporary file being written, removed on any exit or interruption.
CURRENT_TMP=""
cleanup() {
    if [ -n "$CURRENT_TMP" ]; then
        rm -f -- "$CURRENT_TMP"
        CURRENT_TMP=""
    fi
}
trap cleanup EXIT
trap 'cleanup; exit 130' INT
trap 'cleanup; exit 143' TERM HUP

fail() {
    cleanup
    printf 'error: %s\n' "$1" >&2
    exit 1
}

if command -v sha256sum >/dev/null 2>&1; then
    sha256_of() { sha256sum -- "$1" | cut -d' ' -f1; }
elif command -v shasum >/dev/null 2>&1; then
    sha256_of() { shasum -a 256 -- "$1" | cut -d' ' -f1; }
else
    fail "need sha256sum or shasum to verify files"
fi
if command -v sha1sum >/dev/null 2>&1; then
    SHA1=(sha1sum)
elif command -v shasum >/dev/null 2>&1; then
    SHA1=(shasum -a 1)
else
    fail "need sha1sum or shasum to verify files"
fi

if [ -z "$FROM" ] || { [ "$MAPS" -eq 1 ] && [ -z "$MAPS_FROM" ]; }; then
    if ! command -v curl >/dev/null 2>&1 && ! command -v wget >/dev/null 2>&1; then
        fail "need curl or wget to download (or copy a local copy with --from DIR)"
    fi
fi

size_of() { wc -c <"$1" | tr -d ' '; }

# Git blob id: SHA-1 of "blob SIZE\0" followed by the content (what `git hash-object` gives).
blob_of() {
    local size
    size="$(size_of "$1")"
    { printf 'blob %s\0' "$size"; cat -- "$1"; } | "${SHA1[@]}" | cut -d' ' -f1
}

# verify FILE SIZE BLOB SHA256: prints nothing and succeeds, or prints the mismatches.
verify() {
    local file="$1" size="$2" blob="$3" sha="$4" actual problems=""
    if [ "$size" != "-" ]; then
        actual="$(size_of "$file")"
        if [ "$actual" != "$size" ]; then
            problems="${problems}size expected $size bytes, got $actual; "
        fi
    fi
    if [ "$sha" != "-" ]; then
        actual="$(sha256_of "$file")"
        if [ "$actual" != "$sha" ]; then
            problems="${problems}sha256 expected $sha, got $actual; "
        fi
    fi
    if [ "$blob" != "-" ]; then
        actual="$(blob_of "$file")"
        if [ "$actual" != "$blob" ]; then
            problems="${problems}git blob id expected $blob, got $actual; "
        fi
    fi
    if [ -n "$problems" ]; then
        printf '%s' "${problems%; }"
        return 1
    fi
}

describe() {
    local file="$1" sha="$2"
    if [ "$sha" != "-" ]; then
        printf '%s bytes, sha256 %s' "$(size_of "$file")" "$sha"
    else
        printf '%s bytes, git blob id %s' "$(size_of "$file")" "$(blob_of "$file")"
    fi
}

download() {
    local url="$1" out="$2" rc=0 why
    if command -v curl >/dev/null 2>&1; then
        curl -fsSL --retry 2 --retry-delay 1 --connect-timeout 20 -o "$out" -- "$url" || rc=$?
        case "$rc" in
            0) return 0 ;;
            6) why="could not resolve the host" ;;
            7) why="could not connect" ;;
            22) why="the server answered with an HTTP error (file not on the mirror?)" ;;
            28) why="timed out" ;;
            *) why="curl exit status $rc" ;;
        esac
    elif command -v wget >/dev/null 2>&1; then
        wget -q --tries=3 --timeout=20 -O "$out" -- "$url" || rc=$?
        case "$rc" in
            0) return 0 ;;
            4) why="network failure" ;;
            8) why="the server answered with an error (file not on the mirror?)" ;;
            *) why="wget exit status $rc" ;;
        esac
    fi
    printf '%s' "$why"
    return 1
}

# fetch NAME MIRROR SIZE BLOB SHA DEST FROM BASE OPTIONAL
fetch() {
    local name="$1" mirror="$2" size="$3" blob="$4" sha="$5" dest="$6" from="$7" base="$8" optional="$9"
    local target="$dest/$name" origin why
    local tdir tbase
    tdir="$(dirname -- "$target")"
    tbase="$(basename -- "$target")"
    mkdir -p -- "$tdir"
    # Leftovers of a run that was killed too hard for its trap.
    rm -f -- "$tdir/.$tbase.part."*
    if [ -f "$target" ]; then
        if why="$(verify "$target" "$size" "$blob" "$sha")"; then
            printf 'skip   %s (present, verified)\n' "$name"
            return 0
        fi
        printf 'redo   %s: present but does not verify (%s)\n' "$name" "$why"
    fi
    CURRENT_TMP="$tdir/.$tbase.part.$$"
    if [ -n "$from" ]; then
        origin="$from/$name"
        if [ ! -f "$origin" ]; then
            cleanup
            if [ "$optional" = 1 ]; then
                printf 'note   %s not in %s, skipped\n' "$name" "$from"
                return 0
            fi
            case "$name" in
                LASER.txt | aa3_lsr2.mat)
                    fail "$name is missing from $from (it is not in the shared copy: drop --from to download it, or leave the set out)" ;;
                *) fail "$name is missing from $from" ;;
            esac
        fi
        printf 'copy   %s <- %s\n' "$name" "$origin"
        cp -- "$origin" "$CURRENT_TMP" || fail "could not copy $origin to $CURRENT_TMP"
        chmod u+w -- "$CURRENT_TMP"
    else
        if [ -n "$base" ]; then
            origin="$base/${name##*/}"
        else
            origin="https://raw.githubusercontent.com/$mirror"
        fi
        printf 'get    %s <- %s\n' "$name" "$origin"
        if ! why="$(download "$origin" "$CURRENT_TMP")"; then
            fail "could not download $name from $origin: $why.
  Check your network connection (and proxy settings), then re-run; or pass --base-url URL
  for another mirror, or --from DIR to copy a local copy (e.g. ../shared/data/victoria-park)."
        fi
    fi
    if ! why="$(verify "$CURRENT_TMP" "$size" "$blob" "$sha")"; then
        fail "$name from $origin does not verify: $why; the file was deleted"
    fi
    mv -f -- "$CURRENT_TMP" "$target"
    CURRENT_TMP=""
    printf 'ok     %s (%s)\n' "$name" "$(describe "$target" "$sha")"
}

mkdir -p -- "$DEST"
if [ "$SATELLITE" -eq 1 ]; then
    SETS="$SETS,satellite"
fi
printf 'Victoria Park -> %s (sets: %s)\n' "$DEST" "$SETS"
while IFS='|' read -r name set mirror size blob sha; do
    [ -n "$name" ] || continue
    case "$set" in
        detections) [ "$WANT_DETECTIONS" -eq 1 ] || continue ;;
        ascii) [ "$WANT_ASCII" -eq 1 ] || continue ;;
        matlab) [ "$WANT_MATLAB" -eq 1 ] || continue ;;
        satellite) [ "$WANT_SATELLITE" -eq 1 ] || continue ;;
        samples)
            if [ -z "$FROM" ] || [ ! -f "$FROM/$name" ]; then
                continue
            fi
            fetch "$name" "$mirror" "$size" "$blob" "$sha" "$DEST" "$FROM" "" 1
            continue ;;
    esac
    fetch "$name" "$mirror" "$size" "$blob" "$sha" "$DEST" "$FROM" "$BASE_URL" "$AVAILABLE"
done <<<"$VP_FILES"

if [ "$MAPS" -eq 1 ]; then
    mkdir -p -- "$MAPS_DEST"
    printf 'simulator maps -> %s\n' "$MAPS_DEST"
    while IFS='|' read -r name kind mirror size blob sha; do
        [ -n "$name" ] || continue
        if [ "$kind" = csv ]; then
            if [ -z "$MAPS_FROM" ]; then
                continue
            fi
            fetch "$name" "$mirror" "$size" "$blob" "$sha" "$MAPS_DEST" "$MAPS_FROM" "" 1
        else
            fetch "$name" "$mirror" "$size" "$blob" "$sha" "$MAPS_DEST" "$MAPS_FROM" "$MAPS_BASE_URL" 0
        fi
    done <<<"$MAP_FILES"
    if [ -z "$MAPS_FROM" ]; then
        printf 'note   the CSV copies of the maps are not on the mirror; vpslam reads the .mat files\n'
    fi
fi
printf 'done\n'
