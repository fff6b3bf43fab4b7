"""Build the optional compiled kernels: the braking prediction (``prevlane._kernel``) and the
limited-preview Prev-CBF's per-step evaluation (``prevlane._limited_kernel``).

Everything else is configured in ``pyproject.toml``. The extensions are optional: where no C
compiler is available the build goes on without them and prevlane uses the pure-Python paths
(the same algorithms, slower; ``prevlane --version`` says which is in use).
"""

from Cython.Build import cythonize
from setuptools import Extension, setup

extensions = [
    Extension(
        "prevlane._kernel",
        ["prevlane/_kernel.pyx"],
        extra_compile_args=["-O3"],
        optional=True,
    ),
    Extension(
        "prevlane._limited_kernel",
        ["prevlane/_limited_kernel.pyx"],
        # no fused multiply-add: the kernel repeats its pure-Python reference's arithmetic
        extra_compile_args=["-O3", "-ffp-contract=off"],
        optional=True,
    ),
]

compiled = cythonize(extensions, compiler_directives={"language_level": "3"})
for extension in compiled:  # cythonize builds new Extension objects; keep them optional
    extension.optional = True

setup(ext_modules=compiled)
