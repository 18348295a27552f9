/* Preloaded by scripts/sanitize.sh into every process of an ASan test run: dlclose
 * does nothing, so a library loaded at run time (Mesa's GL driver, which libEGL
 * loads and unloads again) stays mapped until exit. LeakSanitizer reports at exit,
 * and a leak in a library already unmapped shows only "<unknown module>" frames that
 * no suppression can name; kept mapped, its frames name the library
 * (tests/sanitizers/lsan.supp). Built without sanitizers: it is also preloaded into
 * the uninstrumented programs the tests start. */
int dlclose(void* handle) {
  (void)handle;
  return 0;
}
