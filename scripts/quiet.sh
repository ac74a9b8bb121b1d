#!/usr/bin/env bash
# Runs a command (pip), hiding the lines pip prints for every configured find-links folder that
# lacks a package; exits with the command's own status.
"$@" 2>&1 | grep -v -e 'is ignored: it is neither a file nor a directory'
exit "${PIPESTATUS[0]}"
