"""The shipped .pyi stubs describe the compiled module: same names, same parameters."""

import ast
import inspect
from pathlib import Path

import octoflex
from octoflex import _core

STUB = Path(octoflex.__file__).with_name("_core.pyi")


def stub_tree():
    return ast.parse(STUB.read_text())


def test_py_typed_and_stub_are_shipped():
    assert Path(octoflex.__file__).with_name("py.typed").exists()
    assert STUB.exists()


def test_every_runtime_name_is_stubbed_and_parameters_match():
    tree = stub_tree()
    stub_funcs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    stub_classes = {n.name: n for n in tree.body if isinstance(n, ast.ClassDef)}
    public = [n for n in dir(_core) if not n.startswith("__")]
    for name in public:
        obj = getattr(_core, name)
        if inspect.isclass(obj):
            assert name in stub_classes, f"class {name} missing from the stub"
            members = {}
            for node in stub_classes[name].body:
                if isinstance(node, ast.FunctionDef):
                    members[node.name] = node
                elif isinstance(node, ast.AnnAssign):
                    members[node.target.id] = node
            for attr in dir(obj):
                if attr.startswith("_") and attr != "__init__":
                    continue
                if attr == "__init__" and "__init__" not in members:
                    continue
                assert attr in members, f"{name}.{attr} missing from the stub"
                node = members[attr]
                rt = getattr(obj, attr)
                if isinstance(node, ast.FunctionDef) and not any(isinstance(d, ast.Name) and d.id == "property" for d in node.decorator_list):
                    target = obj if attr == "__init__" else rt
                    try:
                        sig = inspect.signature(target)
                    except (TypeError, ValueError):
                        continue
                    stub_params = [a.arg for a in node.args.args + node.args.kwonlyargs if a.arg not in ("self",)]
                    stub_params += [node.args.kwarg.arg] if node.args.kwarg else []  # (**params)
                    rt_params = [p for p in sig.parameters if p not in ("self", "$self", "cls")]
                    assert stub_params == rt_params, f"{name}.{attr}: stub {stub_params} vs runtime {rt_params}"
        elif callable(obj):
            assert name in stub_funcs, f"function {name} missing from the stub"
            sig = inspect.signature(obj)
            stub_params = [a.arg for a in stub_funcs[name].args.args]
            assert stub_params == list(sig.parameters), name
        else:
            assert any(isinstance(n, ast.AnnAssign) and n.target.id == name for n in tree.body), name
