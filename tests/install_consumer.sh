#!/usr/bin/env bash
# Installs the build tree into a temporary prefix and builds a consumer
# against it, the way an application would:
#   install_consumer.sh cmake|pkgconfig BUILD_DIR CONSUMER_SRC WORK_DIR CMAKE
# cmake:     find_package(knotcast) + knotcast::codec / knotcast::tracker
# pkgconfig: g++ main.cc $(pkg-config --cflags --libs knotcast)
set -euo pipefail
mode=$1 build=$2 consumer=$3 work=$4 cmake=${5:-cmake}
rm -rf "$work"
mkdir -p "$work"
prefix=$work/prefix
"$cmake" --install "$build" --prefix "$prefix" > "$work/install.log" 2>&1 || { cat "$work/install.log"; exit 1; }
for f in include/knotcast/decoder.h include/knotcast/encoder.h include/knotcast/tracker.h; do
  [ -f "$prefix/$f" ] || { echo "install: $f missing"; exit 1; }
done
libdir=$(find "$prefix" -name knotcast.pc -printf '%h\n' | head -1)
[ -n "$libdir" ] || { echo "install: knotcast.pc missing"; exit 1; }

case $mode in
  cmake)
    "$cmake" -S "$consumer" -B "$work/build" -DCMAKE_PREFIX_PATH="$prefix" -DCMAKE_BUILD_TYPE=Release > "$work/configure.log" 2>&1 ||
      { cat "$work/configure.log"; echo "consumer: configure against the installed package failed"; exit 1; }
    "$cmake" --build "$work/build" > "$work/build.log" 2>&1 || { cat "$work/build.log"; echo "consumer: build failed"; exit 1; }
    "$work/build/consumer"
    ;;
  pkgconfig)
    # Checks every problem, then fails once with the whole list.
    problems=()
    export PKG_CONFIG_PATH=$libdir
    if ! pkg-config --exists knotcast; then echo "pkg-config does not find knotcast in $libdir"; exit 1; fi
    cflags=$(pkg-config --cflags knotcast) && libs=$(pkg-config --libs knotcast) ||
      { echo "pkg-config --cflags --libs knotcast failed"; exit 1; }
    echo "pkg-config --cflags --libs knotcast: $cflags $libs"
    # 1. The flags point into the prefix the package was installed to.
    incdir=$(pkg-config --variable=includedir knotcast)
    pclib=$(pkg-config --variable=libdir knotcast)
    [ -f "$incdir/knotcast/decoder.h" ] ||
      problems+=("includedir=$incdir has no knotcast/decoder.h: the package was installed under $prefix (prefix fixed at configure time?)")
    [ -f "$pclib/libknotcast_codec.a" ] || [ -f "$pclib/libknotcast_codec.so" ] ||
      problems+=("libdir=$pclib has no libknotcast_codec: the package was installed under $prefix")
    # The remaining checks use a copy of the .pc with the prefix corrected,
    # so that they test the link flags alone.
    mkdir -p "$work/pc"
    sed "s|^prefix=.*|prefix=$prefix|" "$libdir/knotcast.pc" > "$work/pc/knotcast.pc"
    export PKG_CONFIG_PATH=$work/pc:$libdir
    # 2. The ordinary use links: g++ main.cc $(pkg-config --cflags --libs knotcast).
    flags="$(pkg-config --cflags knotcast) $(pkg-config --libs knotcast)"
    # CXXFLAGS / LDFLAGS as the build had them (a sanitizer build needs its runtime here too).
    # shellcheck disable=SC2086
    if g++ -std=c++17 ${CXXFLAGS:-} "$consumer/main.cc" -o "$work/consumer_pc" $flags ${LDFLAGS:-} > "$work/link.log" 2>&1; then
      "$work/consumer_pc" || problems+=("the consumer linked with pkg-config --libs does not run")
    else
      problems+=("g++ main.cc \$(pkg-config --cflags --libs knotcast) does not link ($(grep -c 'undefined reference' "$work/link.log") undefined references, e.g. $(grep -m1 -o "undefined reference to \`[^']*'" "$work/link.log")): the libraries are static, but their dependencies are only in Requires.private")
    fi
    # 3. Static linking with --static.
    flags="$(pkg-config --cflags knotcast) $(pkg-config --static --libs knotcast)"
    # shellcheck disable=SC2086
    if g++ -std=c++17 ${CXXFLAGS:-} "$consumer/main.cc" -o "$work/consumer_static" $flags ${LDFLAGS:-} > "$work/link_static.log" 2>&1; then
      "$work/consumer_static" || problems+=("the consumer linked with pkg-config --static --libs does not run")
    else
      problems+=("even g++ main.cc \$(pkg-config --cflags --static --libs knotcast) does not link ($(grep -c 'undefined reference' "$work/link_static.log") undefined references, e.g. $(grep -m1 -o "undefined reference to \`[^']*'" "$work/link_static.log"))")
    fi
    if [ ${#problems[@]} -gt 0 ]; then
      printf 'installed pkg-config package is broken:\n'
      printf '  - %s\n' "${problems[@]}"
      exit 1
    fi
    ;;
  *) echo "unknown mode $mode"; exit 2 ;;
esac
rm -rf "$work"
