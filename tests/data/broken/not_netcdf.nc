block_id,x,y
1,0.0,0.0
