"""Constants shared by the sfm tests (a module called conftest would collide with
the other test folders' conftest modules when imported by name)."""

HELD_OUT = 3   # frame left out of the mapping set, localized in the tests
