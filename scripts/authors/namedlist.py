"""A small replacement for the `namedlist` package, which the authors' planner imports and whose
last release does not load on Python 3.11 (it uses `collections.Mapping`): mutable records with
named fields, positional or keyword construction, defaults, iteration and indexing."""


def namedlist(typename, field_spec, default=None):
    if isinstance(field_spec, str):
        field_spec = field_spec.replace(",", " ").split()
    fields, defaults = [], {}
    for spec in field_spec:
        if isinstance(spec, (tuple, list)):
            fields.append(spec[0])
            defaults[spec[0]] = spec[1]
        else:
            fields.append(spec)
    fields = tuple(fields)

    def init(self, *args, **kwargs):
        if len(args) > len(fields):
            raise TypeError(f"{typename} takes at most {len(fields)} values")
        values = dict(zip(fields, args))
        for name in fields[len(args):]:
            if name in kwargs:
                values[name] = kwargs.pop(name)
            elif name in defaults:
                values[name] = defaults[name]
            elif default is not None:
                values[name] = default
            else:
                raise TypeError(f"{typename}: no value for {name}")
        if kwargs:
            raise TypeError(f"{typename}: unknown fields {sorted(kwargs)}")
        for name in fields:
            setattr(self, name, values[name])

    def values(self):
        return [getattr(self, name) for name in fields]

    return type(typename, (object,), {
        "__slots__": fields,
        "_fields": fields,
        "__init__": init,
        "__iter__": lambda self: iter(values(self)),
        "__len__": lambda self: len(fields),
        "__getitem__": lambda self, i: values(self)[i],
        "__eq__": lambda self, other: values(self) == list(other),
        "__repr__": lambda self: "%s(%s)" % (
            typename, ", ".join(f"{n}={getattr(self, n)!r}" for n in fields)),
    })
