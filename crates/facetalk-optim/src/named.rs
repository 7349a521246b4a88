//! A module's float parameters by path (`blocks.0.film_self.linear.weight`), copied to and from
//! the host. Training keeps its master weights, optimiser moments and EMA as host tensors under
//! these names, so a checkpoint is a plain safetensors file and a resumed run continues exactly.

use std::collections::BTreeMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use burn::tensor::Gradients;

use facetalk_tensor::HostTensor;

/// Every float parameter of `module`, by path, in visiting order.
pub fn named_params<M: Module>(module: &M) -> BTreeMap<String, HostTensor> {
    let mut v = Collect {
        path: Vec::new(),
        grads: None,
        out: BTreeMap::new(),
    };
    module.visit(&mut v);
    v.out
}

/// The gradient of every float parameter that took part in the loss, by path.
pub fn named_grads<M: Module>(module: &M, grads: &Gradients) -> BTreeMap<String, HostTensor> {
    let mut v = Collect {
        path: Vec::new(),
        grads: Some(grads),
        out: BTreeMap::new(),
    };
    module.visit(&mut v);
    v.out
}

/// Replaces every float parameter of `module` by the tensor of the same path in `values`,
/// keeping parameter ids and whether they require gradients. Every missing or mis-shaped path
/// is reported (one line each); paths in `values` the module lacks are reported too.
pub fn assign_params<M: Module>(
    module: M,
    values: &BTreeMap<String, HostTensor>,
) -> Result<M, Vec<String>> {
    let mut m = Assign {
        path: Vec::new(),
        values,
        used: 0,
        problems: Vec::new(),
    };
    let module = module.map(&mut m);
    let mut problems = m.problems;
    if m.used < values.len() {
        let known = named_params(&module);
        problems.extend(
            values
                .keys()
                .filter(|k| !known.contains_key(*k))
                .map(|k| format!("  {k}: unexpected (not a parameter of this model)")),
        );
    }
    if problems.is_empty() {
        Ok(module)
    } else {
        Err(problems)
    }
}

struct Collect<'a> {
    path: Vec<String>,
    grads: Option<&'a Gradients>,
    out: BTreeMap<String, HostTensor>,
}

impl ModuleVisitor for Collect<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let value = match self.grads {
            None => Some(param.val()),
            Some(grads) => param.val().grad(grads),
        };
        if let Some(t) = value {
            self.out
                .insert(self.path.join("."), HostTensor::from_tensor(t));
        }
    }
}

struct Assign<'a> {
    path: Vec<String>,
    values: &'a BTreeMap<String, HostTensor>,
    used: usize,
    problems: Vec<String>,
}

impl ModuleMapper for Assign<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let key = self.path.join(".");
        let Some(value) = self.values.get(&key) else {
            self.problems.push(format!(
                "  {key}: missing (expected shape {:?})",
                param.lazy_shape().dims::<D>()
            ));
            return param;
        };
        let expected = param.lazy_shape().dims::<D>().to_vec();
        if value.shape != expected {
            self.problems.push(format!(
                "  {key}: expected shape {expected:?}, found {:?}",
                value.shape
            ));
            return param;
        }
        self.used += 1;
        let require_grad = param.is_require_grad();
        param.map(|old| {
            let device = old.device();
            let shape: [usize; D] = value.shape.clone().try_into().expect("rank checked above");
            Tensor::from_data(TensorData::new(value.data.clone(), shape), &device)
                .set_require_grad(require_grad)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};

    #[derive(Module, Debug)]
    struct Net {
        layers: Vec<Linear>,
        scale: Param<Tensor<1>>,
    }

    fn net(device: &Device) -> Net {
        Net {
            layers: vec![
                LinearConfig::new(3, 4).init(device),
                LinearConfig::new(4, 2).init(device),
            ],
            scale: Param::from_tensor(Tensor::ones([2], device)),
        }
    }

    #[test]
    fn parameters_round_trip_by_path_and_gradients_carry_the_same_names() {
        let device = Device::flex().autodiff();
        let a = net(&device);
        let names = named_params(&a);
        let keys: Vec<&str> = names.keys().map(String::as_str).collect();
        assert_eq!(
            keys,
            [
                "layers.0.bias",
                "layers.0.weight",
                "layers.1.bias",
                "layers.1.weight",
                "scale"
            ]
        );
        assert_eq!(names["layers.0.weight"].shape, [3, 4]);

        // Assigning a's values to a freshly initialised b makes them compute the same thing.
        let b = assign_params(net(&device), &names).expect("same structure");
        let x = Tensor::<2>::from_floats([[0.3, -1.0, 2.0]], &device);
        let run = |n: &Net| {
            let h = n.layers[1].forward(n.layers[0].forward(x.clone()));
            h * n.scale.val().unsqueeze_dim(0)
        };
        let (ya, yb) = (run(&a), run(&b));
        assert_eq!(
            HostTensor::from_tensor(ya.clone()),
            HostTensor::from_tensor(yb.clone())
        );

        // Assigned parameters still take part in autodiff, under the same names.
        let grads = yb.sum().backward();
        let g = named_grads(&b, &grads);
        assert_eq!(
            g.keys().collect::<Vec<_>>(),
            names.keys().collect::<Vec<_>>()
        );
        assert_eq!(g["scale"].shape, [2]);
        assert!(g["layers.0.weight"].data.iter().any(|&v| v != 0.0));
    }

    #[test]
    fn mismatches_are_all_reported() {
        let device = Device::flex();
        let mut names = named_params(&net(&device));
        names.remove("layers.1.bias");
        names.insert(
            "layers.0.weight".into(),
            HostTensor::new(vec![4, 3], vec![0.0; 12]),
        );
        names.insert("extra".into(), HostTensor::new(vec![1], vec![0.0]));
        let problems = assign_params(net(&device), &names).expect_err("mismatched");
        let text = problems.join("\n");
        assert!(text.contains("layers.1.bias: missing"), "{text}");
        assert!(
            text.contains("layers.0.weight: expected shape [3, 4], found [4, 3]"),
            "{text}"
        );
        assert!(text.contains("extra: unexpected"), "{text}");
    }
}
