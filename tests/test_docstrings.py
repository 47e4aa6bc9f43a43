"""Every public function, class and method of the project's packages has a docstring (numpydoc on the public
API): each module's ``__all__`` is the public API, and what it lists is checked, methods included."""

import functools
import importlib
import inspect
import pkgutil

import pytest

PACKAGES = ["rtcore", "estimation", "shared_control", "safety", "rl", "live", "dualtrain"]


def _modules():
    for name in PACKAGES:
        pkg = importlib.import_module(name)
        yield pkg
        for info in pkgutil.iter_modules(pkg.__path__):
            if not info.name.startswith("_"):
                yield importlib.import_module(f"{name}.{info.name}")


def _missing():
    missing, checked = [], 0
    for mod in _modules():
        for name in getattr(mod, "__all__", []):
            obj = getattr(mod, name, None)
            if not (inspect.isfunction(obj) or inspect.isclass(obj)) or obj.__module__.split(".")[0] not in PACKAGES:
                continue
            checked += 1
            if not inspect.getdoc(obj):
                missing.append(f"{obj.__module__}.{name}")
            if inspect.isclass(obj):
                for meth, fn in vars(obj).items():
                    member = inspect.isfunction(fn) or isinstance(fn, (property, functools.cached_property))
                    if meth.startswith("_") or not member:
                        continue
                    checked += 1
                    if not (fn.__doc__ or "").strip() and not _inherited_doc(obj, meth):
                        missing.append(f"{obj.__module__}.{name}.{meth}")
    return missing, checked


def _inherited_doc(cls, name) -> bool:
    """A method that implements a documented protocol or base method carries that documentation."""
    return any((getattr(getattr(base, name, None), "__doc__", None) or "").strip() for base in cls.__mro__[1:])


def test_every_public_object_has_a_docstring():
    missing, checked = _missing()
    assert checked > 150  # the walk found the API
    assert not missing, f"{len(missing)} public objects without a docstring:\n" + "\n".join(sorted(missing))


@pytest.mark.parametrize("name", PACKAGES)
def test_every_package_states_its_public_api(name):
    pkg = importlib.import_module(name)
    assert pkg.__doc__ and getattr(pkg, "__all__", None), name
