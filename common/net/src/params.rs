//! The network's parameters as named f32 tensors for the wire (weights broadcast), in name
//! order, and loading them back into a `VarStore` with every name and shape checked.

use crate::error::NetError;
use essg_proto::wire::NamedTensor;
use tch::{nn::VarStore, Device, Kind, Tensor};

/// Every variable of `vs`, sorted by name.
pub fn export(vs: &VarStore) -> Vec<NamedTensor> {
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars.into_iter()
        .map(|(name, t)| {
            let t = t.to_device(Device::Cpu).to_kind(Kind::Float).contiguous();
            let n = t.numel();
            let mut data = vec![0u8; n * 4];
            t.copy_data_u8(&mut data, n);
            NamedTensor { name, shape: t.size(), data }
        })
        .collect()
}

/// Copies `tensors` into the variables of `vs`; refuses a missing, extra or misshapen one.
pub fn import(vs: &VarStore, tensors: &[NamedTensor]) -> Result<(), NetError> {
    let vars = vs.variables();
    if vars.len() != tensors.len() {
        return Err(NetError::Weights(format!("the weights hold {} tensors, this network has {}", tensors.len(), vars.len())));
    }
    let mut staged = Vec::with_capacity(tensors.len());
    for t in tensors {
        let var = vars
            .get(&t.name)
            .ok_or_else(|| NetError::Weights(format!("the weights hold tensor {:?}, which this network does not have", t.name)))?;
        if var.size() != t.shape {
            return Err(NetError::Weights(format!("tensor {:?} of shape {:?}, this network's is {:?}", t.name, t.shape, var.size())));
        }
        if t.data.len() != var.numel() * 4 {
            return Err(NetError::Weights(format!("tensor {:?}: {} bytes for {} values", t.name, t.data.len(), var.numel())));
        }
        staged.push((var, Tensor::from_data_size(&t.data, &t.shape, Kind::Float)));
    }
    tch::no_grad(|| {
        for (var, src) in staged {
            let mut v = var.shallow_clone();
            v.copy_(&src.to_device(v.device()));
        }
    });
    Ok(())
}
