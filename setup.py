"""Build the optional compiled braking-prediction kernel (``prevlane._kernel``).

Everything else is configured in ``pyproject.toml``. The extension is optional: where no C
compiler is available the build goes on without it and prevlane uses the pure-Python path
(the same algorithm, slower; ``prevlane --version`` says which is in use).
"""

from Cython.Build import cythonize
from setuptools import Extension, setup

extensions = [
    Extension(
        "prevlane._kernel",
        ["prevlane/_kernel.pyx"],
        extra_compile_args=["-O3"],
        optional=True,
    )
]

compiled = cythonize(extensions, compiler_directives={"language_level": "3"})
for extension in compiled:  # cythonize builds new Extension objects; keep them optional
    extension.optional = True

setup(ext_modules=compiled)
